//! The mesh pass: the scene's geometry, lighting and pipeline on the GPU, shared by all users.
//!
//! Made once per scene: one vertex and one index buffer holding every mesh, one uniform buffer
//! of per-mesh transforms and albedos (selected per draw with a dynamic offset), one lighting
//! uniform, and the pipeline. Per user there are the attachments and the camera uniform
//! (group 0), [`SceneTargets`], held in [`FrameTargets`](super::FrameTargets). Bind group 1
//! (`Lighting`) binds the scene's light list, shadow maps and SH environment coefficients; the
//! shadow maps are recorded once per frame, before any view's mesh pass.

use std::num::NonZeroU64;
use std::ops::Range;

use glam::DMat3;
use mrdome_protocol::Pose;
use wgpu::util::DeviceExt;

use super::frame::Imposter;
use super::lights::{Casters, LightsGpu};
use super::pass::Pass;
use super::plan::ViewPlan;
use super::projection::PixelRect;
use super::wgpu_util::Target;
use super::{GpuError, projection};
use mrdome_model::scene::{Scene, Vertex};

/// Linear-light colour target: f16 keeps values above 1 for colour transfer and avoids the
/// banding an 8-bit linear target would put in the shadows.
pub(super) const COLOR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba16Float;
pub(super) const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;

/// The depth every view draw writes: reversed Z (near 1, infinity 0), the nearest wins. The
/// meshes, the people's cards into the real depth and the phantoms into theirs all draw so.
pub(super) fn nearest_wins() -> wgpu::DepthStencilState {
    wgpu::DepthStencilState {
        format: DEPTH_FORMAT,
        depth_write_enabled: Some(true),
        depth_compare: Some(wgpu::CompareFunction::Greater),
        stencil: Default::default(),
        bias: Default::default(),
    }
}

/// Group 0 of `scene.wgsl`: one user's camera for one frame.
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
pub(super) struct FrameUniforms {
    clip_from_world: [[f32; 4]; 4],
    camera_position: [f32; 4],
}

impl FrameUniforms {
    pub fn new(pose: &Pose, width: u32, height: u32) -> Self {
        let p = pose.position;
        Self {
            clip_from_world: projection::clip_from_world(pose, width, height)
                .as_mat4()
                .to_cols_array_2d(),
            camera_position: [p[0], p[1], p[2], 1.0],
        }
    }
}

/// Group 1, binding 0 of `scene.wgsl`.
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
struct LightingUniforms {
    ambient: [f32; 4],
    /// x: SH bands of E(n) (order + 1), 0 without; y: transfer coefficients per vertex.
    environment: [u32; 4],
    /// Irradiance coefficients with the basis normalisation folded in (see `scene.wgsl`).
    sh: [[f32; 4]; 25],
    /// Radiance coefficients, for precomputed transfer.
    sh_radiance: [[f32; 4]; 25],
}

impl LightingUniforms {
    fn new(scene: &Scene) -> Self {
        let a = scene.ambient;
        let (mut sh, mut sh_radiance) = ([[0.0f32; 4]; 25], [[0.0f32; 4]; 25]);
        let mut bands = 0;
        let mut per_vertex = 0;
        if let Some(env) = &scene.environment {
            (sh, sh_radiance) = environment_uniforms(env.order, &env.radiance);
            // Precomputed transfer replaces E(n) where the scene has it.
            if env.transfer.is_some() {
                per_vertex = mrdome_model::sh::basis::coefficient_count(env.order) as u32;
            } else {
                bands = env.order as u32 + 1;
            }
        }
        Self {
            ambient: [a[0], a[1], a[2], 0.0],
            environment: [bands, per_vertex, 0, 0],
            sh,
            sh_radiance,
        }
    }
}

/// Radiance coefficients L_lm as the shaders take them (DESIGN's order, one `vec4` each), for
/// the mesh pass's precomputed transfer and the phantoms' shadows.
pub(super) fn radiance_uniforms(radiance: &[[f64; 3]]) -> [[f32; 4]; 25] {
    let mut out = [[0.0f32; 4]; 25];
    for (slot, c) in out.iter_mut().zip(radiance) {
        *slot = [c[0] as f32, c[1] as f32, c[2] as f32, 0.0];
    }
    out
}

/// `Lighting.sh` and `Lighting.sh_radiance` of `scene.wgsl` for an environment of `order`
/// with these radiance coefficients: the irradiance coefficients A_l L_lm with the basis
/// normalisation folded in, and the radiance itself.
fn environment_uniforms(order: usize, radiance: &[[f64; 3]]) -> ([[f32; 4]; 25], [[f32; 4]; 25]) {
    use mrdome_model::sh::basis;
    let mut sh = [[0.0f32; 4]; 25];
    // Callers pass the scene's own order and checked coefficients.
    if let Ok(r) = basis::ShCoefficients::new(order, radiance.to_vec()) {
        let irradiance = mrdome_model::sh::irradiance::irradiance_coefficients(&r);
        for l in 0..=order {
            for m in -(l as i64)..=(l as i64) {
                let k = basis::normalisation(l, m.unsigned_abs() as usize);
                let c = irradiance.get(l, m);
                sh[basis::index(l, m)] =
                    [(c[0] * k) as f32, (c[1] * k) as f32, (c[2] * k) as f32, 0.0];
            }
        }
    }
    (sh, radiance_uniforms(radiance))
}

/// Group 2 of `scene.wgsl`: one mesh's transform and material.
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
struct MeshUniforms {
    world_from_model: [[f32; 4]; 4],
    /// WGSL `mat3x3<f32>`: three columns, each padded to 16 bytes.
    normal_from_model: [[f32; 4]; 3],
    albedo: [f32; 4],
}

#[derive(Debug)]
struct Draw {
    indices: Range<u32>,
    base_vertex: i32,
    uniform_offset: u32,
}

/// The mesh pass's attachments and camera bind group for one view (one user's frames of one
/// size); the fire, the phantoms and the imposters draw with the same camera.
#[derive(Debug)]
pub(super) struct SceneTargets {
    pub colour: Target,
    pub depth: Target,
    /// Which object each pixel shows ([`OBJECT_FORMAT`], 0 = none), written by frames matched
    /// object by object.
    pub objects: Target,
    pub frame: wgpu::BindGroup,
}

/// The object target's format: object 1..=`color_transfer::MAX_OBJECTS` of a pixel.
pub(super) const OBJECT_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::R8Uint;

/// The object of scene mesh `index`: its index + 1, or 0 past the last object told apart.
fn object_of(index: usize) -> f32 {
    if index < mrdome_model::color_transfer::MAX_OBJECTS {
        (index + 1) as f32
    } else {
        0.0
    }
}

#[derive(Debug)]
pub(super) struct ScenePass {
    /// Colour only, and colour with each pixel's object (`fs_objects`).
    pipelines: [wgpu::RenderPipeline; 2],
    frame_layout: wgpu::BindGroupLayout,
    lighting_layout: wgpu::BindGroupLayout,
    mesh_layout: wgpu::BindGroupLayout,
    lighting: wgpu::BindGroup,
    /// `Lighting`, rewritten where a live environment capture changes the light.
    lighting_buffer: wgpu::Buffer,
    transfer_buffer: wgpu::Buffer,
    /// SH_BANDS and TRANSFER_COUNT.
    sh_constants: [(&'static str, f64); 2],
    shadow_settings: mrdome_model::lights::ShadowSettings,
    bounds: mrdome_model::scene::Aabb,
    casters: Vec<mrdome_model::scene::Aabb>,
    meshes: wgpu::BindGroup,
    vertices: wgpu::Buffer,
    indices: wgpu::Buffer,
    draws: Vec<Draw>,
    /// The phantoms' own triangles in the same buffers, with an identity transform: drawn into
    /// virtual lights' shadow maps only, never into a view.
    phantom_casters: Option<Draw>,
    /// The direct lights and their shadow maps, which the phantoms read too.
    lights: LightsGpu,
}

fn uniform_entry(
    binding: u32,
    visibility: wgpu::ShaderStages,
    size: usize,
    dynamic: bool,
) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Uniform,
            has_dynamic_offset: dynamic,
            min_binding_size: NonZeroU64::new(size as u64),
        },
        count: None,
    }
}

impl ScenePass {
    /// Uploads the scene's meshes and builds the pipeline; `None` for a scene without meshes,
    /// whose frames then skip the pass entirely.
    pub fn new(device: &wgpu::Device, scene: &Scene) -> Result<Option<Self>, GpuError> {
        if scene.meshes.is_empty() {
            return Ok(None);
        }
        let stages = wgpu::ShaderStages::VERTEX_FRAGMENT;
        let layout = |label, entry| {
            device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
                label: Some(label),
                entries: &[entry],
            })
        };
        let frame_layout = layout(
            "scene frame",
            uniform_entry(0, stages, size_of::<FrameUniforms>(), false),
        );
        let [l3, l4, l5] = LightsGpu::layout_entries();
        let lighting_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("scene lighting"),
            entries: &[
                uniform_entry(0, stages, size_of::<LightingUniforms>(), false),
                wgpu::BindGroupLayoutEntry {
                    binding: 1,
                    visibility: wgpu::ShaderStages::VERTEX,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Storage { read_only: true },
                        has_dynamic_offset: false,
                        min_binding_size: NonZeroU64::new(4),
                    },
                    count: None,
                },
                l3,
                l4,
                l5,
            ],
        });
        let mesh_layout = layout(
            "scene meshes",
            uniform_entry(0, stages, size_of::<MeshUniforms>(), true),
        );
        let casters: Vec<mrdome_model::scene::Aabb> = scene
            .meshes
            .iter()
            .map(|m| m.world_bounds)
            .chain(scene.phantoms.iter().map(|p| p.world_bounds()))
            .collect();
        let lights = LightsGpu::new(
            device,
            &scene.lights,
            scene.shadow_settings,
            scene.bounds(),
            casters.clone(),
            &mesh_layout,
        );

        let lighting_buffer = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("scene lighting"),
            contents: bytemuck::bytes_of(&LightingUniforms::new(scene)),
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        });
        // Every mesh's transfer vectors in the vertex buffer's order; one unused word when the
        // scene has none, since a binding cannot be empty (the shader reads none of it then).
        let mut transfer: Vec<f32> = scene
            .environment
            .as_ref()
            .and_then(|e| e.transfer.as_ref())
            .map(|t| {
                t.iter()
                    .flat_map(|m| m.coefficients.iter().copied())
                    .collect()
            })
            .unwrap_or_default();
        if transfer.is_empty() {
            transfer.push(0.0);
        }
        let transfer_buffer = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("scene transfer"),
            contents: bytemuck::cast_slice(&transfer),
            usage: wgpu::BufferUsages::STORAGE,
        });
        let lighting = Self::lighting_group(
            device,
            &lighting_layout,
            &lighting_buffer,
            &transfer_buffer,
            &lights,
        );

        // Every mesh in one vertex and one index buffer; each draw names its own range.
        let stride = (size_of::<MeshUniforms>() as u32)
            .next_multiple_of(device.limits().min_uniform_buffer_offset_alignment);
        let mut vertices: Vec<Vertex> = Vec::new();
        let mut indices: Vec<u32> = Vec::new();
        let slots = scene.meshes.len() + usize::from(!scene.phantoms.is_empty());
        let mut uniforms = vec![0u8; stride as usize * slots];
        let mut draws = Vec::with_capacity(scene.meshes.len());
        for (i, mesh) in scene.meshes.iter().enumerate() {
            let too_large = || {
                GpuError::SceneTooLarge(format!(
                    "mesh {:?} starts past 2^31 vertices or indices",
                    mesh.id
                ))
            };
            let base_vertex = i32::try_from(vertices.len()).map_err(|_| too_large())?;
            let first = u32::try_from(indices.len()).map_err(|_| too_large())?;
            let last =
                u32::try_from(indices.len() + mesh.indices.len()).map_err(|_| too_large())?;
            vertices.extend_from_slice(&mesh.vertices);
            indices.extend_from_slice(&mesh.indices);
            let offset = stride * i as u32;
            draws.push(Draw {
                indices: first..last,
                base_vertex,
                uniform_offset: offset,
            });
            let world_from_model = mesh.transform.world_from_model();
            let normal = DMat3::from_mat4(world_from_model)
                .inverse()
                .transpose()
                .as_mat3();
            let a = mesh.albedo;
            let block = MeshUniforms {
                world_from_model: world_from_model.as_mat4().to_cols_array_2d(),
                normal_from_model: [
                    normal.x_axis.extend(0.0).to_array(),
                    normal.y_axis.extend(0.0).to_array(),
                    normal.z_axis.extend(0.0).to_array(),
                ],
                albedo: [a[0], a[1], a[2], object_of(i)],
            };
            uniforms[offset as usize..offset as usize + size_of::<MeshUniforms>()]
                .copy_from_slice(bytemuck::bytes_of(&block));
        }
        let phantom_casters = (!scene.phantoms.is_empty())
            .then(|| {
                let too_large = || GpuError::SceneTooLarge("phantoms past 2^31 vertices".into());
                let base_vertex = i32::try_from(vertices.len()).map_err(|_| too_large())?;
                let first = u32::try_from(indices.len()).map_err(|_| too_large())?;
                for (k, corners) in scene
                    .phantoms
                    .iter()
                    .flat_map(|p| p.triangles())
                    .enumerate()
                {
                    let normal = (corners[1] - corners[0])
                        .cross(corners[2] - corners[0])
                        .normalize_or_zero()
                        .as_vec3()
                        .to_array();
                    vertices.extend(corners.map(|c| Vertex {
                        position: c.as_vec3().to_array(),
                        normal,
                    }));
                    let k = u32::try_from(3 * k).map_err(|_| too_large())?;
                    indices.extend([k, k + 1, k + 2]);
                }
                let last = u32::try_from(indices.len()).map_err(|_| too_large())?;
                let offset = stride * scene.meshes.len() as u32;
                let identity = MeshUniforms {
                    world_from_model: glam::Mat4::IDENTITY.to_cols_array_2d(),
                    normal_from_model: [
                        [1.0, 0.0, 0.0, 0.0],
                        [0.0, 1.0, 0.0, 0.0],
                        [0.0, 0.0, 1.0, 0.0],
                    ],
                    albedo: [0.0; 4],
                };
                uniforms[offset as usize..offset as usize + size_of::<MeshUniforms>()]
                    .copy_from_slice(bytemuck::bytes_of(&identity));
                Ok::<_, GpuError>(Draw {
                    indices: first..last,
                    base_vertex,
                    uniform_offset: offset,
                })
            })
            .transpose()?;
        let init = |label, contents, usage| {
            device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents,
                usage,
            })
        };
        let vertex_buffer = init(
            "scene vertices",
            bytemuck::cast_slice(&vertices),
            wgpu::BufferUsages::VERTEX,
        );
        let index_buffer = init(
            "scene indices",
            bytemuck::cast_slice(&indices),
            wgpu::BufferUsages::INDEX,
        );
        let mesh_buffer = init("scene meshes", &uniforms, wgpu::BufferUsages::UNIFORM);
        let meshes = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("scene meshes"),
            layout: &mesh_layout,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                    buffer: &mesh_buffer,
                    offset: 0,
                    size: NonZeroU64::new(size_of::<MeshUniforms>() as u64),
                }),
            }],
        });

        let shading = LightingUniforms::new(scene).environment;
        let sh_constants = [
            ("SH_BANDS", f64::from(shading[0])),
            ("TRANSFER_COUNT", f64::from(shading[1])),
        ];
        let [count, grid, shadows] = lights.constants();
        let pipelines = Self::pipelines(
            device,
            &[&frame_layout, &lighting_layout, &mesh_layout],
            &[sh_constants[0], sh_constants[1], count, grid, shadows],
        );
        Ok(Some(Self {
            pipelines,
            frame_layout,
            lighting_layout,
            mesh_layout,
            lighting,
            lighting_buffer,
            transfer_buffer,
            sh_constants,
            shadow_settings: scene.shadow_settings,
            bounds: scene.bounds(),
            casters,
            meshes,
            vertices: vertex_buffer,
            indices: index_buffer,
            draws,
            phantom_casters,
            lights,
        }))
    }

    /// The mesh pipelines: colour only, and colour with each pixel's object.
    fn pipelines(
        device: &wgpu::Device,
        layouts: &[&wgpu::BindGroupLayout; 3],
        constants: &[(&str, f64)],
    ) -> [wgpu::RenderPipeline; 2] {
        [false, true].map(|objects| Self::pipeline(device, layouts, constants, objects))
    }

    fn pipeline(
        device: &wgpu::Device,
        layouts: &[&wgpu::BindGroupLayout; 3],
        constants: &[(&str, f64)],
        objects: bool,
    ) -> wgpu::RenderPipeline {
        let module = super::shader_module(device, "scene.wgsl", mrdome_shaders::SCENE);
        let layout = super::pipeline_layout(device, "scene", layouts);
        let attributes = wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3];
        device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("scene"),
            layout: Some(&layout),
            vertex: wgpu::VertexState {
                module: &module,
                entry_point: Some("vs_main"),
                compilation_options: wgpu::PipelineCompilationOptions {
                    constants,
                    ..Default::default()
                },
                buffers: &[Some(wgpu::VertexBufferLayout {
                    array_stride: size_of::<Vertex>() as u64,
                    step_mode: wgpu::VertexStepMode::Vertex,
                    attributes: &attributes,
                })],
            },
            primitive: wgpu::PrimitiveState {
                topology: wgpu::PrimitiveTopology::TriangleList,
                // No culling: user meshes come with either winding (and the shader lights both
                // sides), and a camera inside a mesh should see its inside, not nothing.
                cull_mode: None,
                ..Default::default()
            },
            depth_stencil: Some(nearest_wins()),
            multisample: Default::default(),
            fragment: Some(wgpu::FragmentState {
                module: &module,
                entry_point: Some(if objects { "fs_objects" } else { "fs_main" }),
                compilation_options: wgpu::PipelineCompilationOptions {
                    constants,
                    ..Default::default()
                },
                targets: &[
                    Some(wgpu::ColorTargetState {
                        format: COLOR_FORMAT,
                        blend: None,
                        write_mask: wgpu::ColorWrites::ALL,
                    }),
                    objects.then_some(wgpu::ColorTargetState {
                        format: OBJECT_FORMAT,
                        blend: None,
                        write_mask: wgpu::ColorWrites::ALL,
                    }),
                ][..if objects { 2 } else { 1 }],
            }),
            multiview_mask: None,
            cache: None,
        })
    }

    /// Lights every later frame by an environment of `order` with these radiance
    /// coefficients (a live capture): rewrites the two SH arrays of `Lighting` in place.
    pub fn set_environment(&self, queue: &wgpu::Queue, order: usize, radiance: &[[f64; 3]]) {
        let (sh, sh_radiance) = environment_uniforms(order, radiance);
        let mut bytes = Vec::with_capacity(2 * size_of_val(&sh));
        bytes.extend_from_slice(bytemuck::bytes_of(&sh));
        bytes.extend_from_slice(bytemuck::bytes_of(&sh_radiance));
        // `sh` and `sh_radiance` are the last two fields, adjacent.
        let offset = std::mem::offset_of!(LightingUniforms, sh) as u64;
        queue.write_buffer(&self.lighting_buffer, offset, &bytes);
    }

    /// The direct lights and shadow maps.
    pub fn lights(&self) -> &LightsGpu {
        &self.lights
    }

    /// The direct lights and shadow maps, to give them the people or forget what they hold.
    pub fn lights_mut(&mut self) -> &mut LightsGpu {
        &mut self.lights
    }

    /// Replaces the direct lights by `lights`: in place when the pipelines and shadow maps
    /// fit them (the same count, the same shadow maps), else with new ones (a pipeline
    /// compile: a light added or removed). Users' bind groups stay valid either way; a
    /// rebuilt pass's phantoms must be rebuilt by the caller (`true` is returned then).
    pub fn replace_lights(
        &mut self,
        device: &wgpu::Device,
        lights: &[mrdome_model::lights::DirectLight],
    ) -> bool {
        if self.lights.set_lights(lights).is_ok() {
            return false;
        }
        let fresh = LightsGpu::new(
            device,
            lights,
            self.shadow_settings,
            self.bounds,
            self.casters.clone(),
            &self.mesh_layout,
        );
        self.lighting = Self::lighting_group(
            device,
            &self.lighting_layout,
            &self.lighting_buffer,
            &self.transfer_buffer,
            &fresh,
        );
        let [count, grid, shadows] = fresh.constants();
        self.pipelines = Self::pipelines(
            device,
            &[&self.frame_layout, &self.lighting_layout, &self.mesh_layout],
            &[
                self.sh_constants[0],
                self.sh_constants[1],
                count,
                grid,
                shadows,
            ],
        );
        self.lights = fresh;
        true
    }

    fn lighting_group(
        device: &wgpu::Device,
        layout: &wgpu::BindGroupLayout,
        lighting: &wgpu::Buffer,
        transfer: &wgpu::Buffer,
        lights: &LightsGpu,
    ) -> wgpu::BindGroup {
        let [e3, e4, e5] = lights.entries();
        device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("scene lighting"),
            layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: lighting.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: transfer.as_entire_binding(),
                },
                e3,
                e4,
                e5,
            ],
        })
    }

    /// Draws into `encoder` the shadow-map layers whose content changed since they were last
    /// drawn (all at start-up, then after `LightsGpu::set_lights` or `LightsGpu::set_people`),
    /// the meshes by this pass and the people's cards by `draw_cards` (see
    /// `LightsGpu::record_if_stale`); returns the number of layers drawn.
    pub fn record_shadows_if_stale(
        &mut self,
        queue: &wgpu::Queue,
        encoder: &mut wgpu::CommandEncoder,
        draw_cards: impl Fn(&mut wgpu::RenderPass<'_>, usize, &[Imposter]),
    ) -> usize {
        let (vertices, indices, draws, meshes) =
            (&self.vertices, &self.indices, &self.draws, &self.meshes);
        let draw_meshes = |pass: &mut wgpu::RenderPass<'_>| {
            pass.set_vertex_buffer(0, vertices.slice(..));
            pass.set_index_buffer(indices.slice(..), wgpu::IndexFormat::Uint32);
            for draw in draws {
                pass.set_bind_group(1, meshes, &[draw.uniform_offset]);
                pass.draw_indexed(draw.indices.clone(), draw.base_vertex, 0..1);
            }
        };
        let phantoms = self.phantom_casters.as_ref();
        let draw_phantoms = |pass: &mut wgpu::RenderPass<'_>| {
            if let Some(draw) = phantoms {
                pass.set_bind_group(1, meshes, &[draw.uniform_offset]);
                pass.draw_indexed(draw.indices.clone(), draw.base_vertex, 0..1);
            }
        };
        let casters = Casters {
            meshes: draw_meshes,
            phantoms: draw_phantoms,
            cards: draw_cards,
        };
        self.lights.record_if_stale(queue, encoder, casters)
    }

    /// The layout of group 0 (one user's camera), which the imposter draw shares.
    pub fn frame_layout(&self) -> &wgpu::BindGroupLayout {
        &self.frame_layout
    }

    /// Group 0 for one user's frame uniforms, which live at `offset` in `uniforms`.
    pub fn frame_bind_group(
        &self,
        device: &wgpu::Device,
        uniforms: &wgpu::Buffer,
        offset: u64,
    ) -> wgpu::BindGroup {
        device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("scene frame"),
            layout: &self.frame_layout,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                    buffer: uniforms,
                    offset,
                    size: NonZeroU64::new(size_of::<FrameUniforms>() as u64),
                }),
            }],
        })
    }

    /// Records the pass: clears colour to transparent black (coverage 0) and depth to 0 (far),
    /// then draws every mesh.
    /// With `objects`, each pixel's object is written beside its colour (cleared to 0).
    fn draw(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        colour: &wgpu::TextureView,
        depth: &wgpu::TextureView,
        objects: Option<&wgpu::TextureView>,
        frame: &wgpu::BindGroup,
        scissor: PixelRect,
    ) {
        let attachment = |view| {
            Some(wgpu::RenderPassColorAttachment {
                view,
                depth_slice: None,
                resolve_target: None,
                ops: wgpu::Operations {
                    load: wgpu::LoadOp::Clear(wgpu::Color::TRANSPARENT),
                    store: wgpu::StoreOp::Store,
                },
            })
        };
        let attachments = [Some(colour), objects].map(|v| v.and_then(attachment));
        let used = if objects.is_some() { 2 } else { 1 };
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("scene"),
            color_attachments: &attachments[..used],
            depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                view: depth,
                // The composite compares it with the imposters' depth.
                depth_ops: Some(wgpu::Operations {
                    load: wgpu::LoadOp::Clear(0.0),
                    store: wgpu::StoreOp::Store,
                }),
                stencil_ops: None,
            }),
            timestamp_writes: None,
            occlusion_query_set: None,
            multiview_mask: None,
        });
        // Only the pixels the meshes can reach are rasterised (and later composited).
        pass.set_scissor_rect(scissor.x, scissor.y, scissor.width, scissor.height);
        pass.set_pipeline(&self.pipelines[usize::from(objects.is_some())]);
        pass.set_bind_group(0, frame, &[]);
        pass.set_bind_group(1, &self.lighting, &[]);
        pass.set_vertex_buffer(0, self.vertices.slice(..));
        pass.set_index_buffer(self.indices.slice(..), wgpu::IndexFormat::Uint32);
        for draw in &self.draws {
            pass.set_bind_group(2, &self.meshes, &[draw.uniform_offset]);
            pass.draw_indexed(draw.indices.clone(), draw.base_vertex, 0..1);
        }
    }
}

impl Pass for ScenePass {
    type View<'v> = &'v SceneTargets;

    /// The meshes, inside the screen rectangle of their bounds; nothing when none are in view.
    fn record(&mut self, encoder: &mut wgpu::CommandEncoder, plan: &ViewPlan, view: &SceneTargets) {
        if let Some(rect) = plan.render.drawn() {
            let objects = plan.matches_objects().then_some(&view.objects.view);
            self.draw(
                encoder,
                &view.colour.view,
                &view.depth.view,
                objects,
                &view.frame,
                rect,
            );
        }
    }
}
