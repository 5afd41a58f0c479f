//! Phantom shadows on the GPU (`shaders/src/phantom.wgsl`): the scene's phantoms (proxy
//! geometry of real surfaces) drawn in a user's view into a shadow target, rgb = the ratio of
//! environment light with the virtual meshes to without, a = 1 where a phantom is. The
//! composite multiplies the video by it, so the bunny's soft shadow falls on the real table
//! and follows the room's light. The transfer vectors come from the scene
//! ([`PhantomShadow`](mrdome_model::scene::PhantomShadow)); this pass is made once per scene, only
//! when it has phantoms and precomputed transfer.
//!
//! In a scene that keys, phantoms also give real things depth: drawn into the user's
//! phantom-depth target (nearest wins), which the composite takes with the people's real depth,
//! so that a virtual object in front of a real table is drawn over the video and one behind it
//! is hidden. And the same pass lights real people: after the phantoms it draws the other
//! people's cards (alpha-tested against the imposter atlas, far to near, and tested against the
//! phantoms' depth so that a table in front of a person keeps its own light) into the same
//! targets, with the two factors of `imposter::relit_person` that the composite turns into the
//! person's albedo from the video times the virtual light on them (`phantom.wgsl`).

use std::num::NonZeroU64;

use wgpu::util::DeviceExt;

use super::lights::LightsGpu;
use super::pass::Pass;
use super::plan::{Phantoms, ViewPlan};
use super::projection::PixelRect;
use super::scene_pass::DEPTH_FORMAT;
use super::wgpu_util::Target;
use mrdome_model::scene::Scene;

/// The shadow target's format: ratios in [0, 1] interpolated across the surface.
pub(super) const SHADOW_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba16Float;

/// `Shading` of `phantom.wgsl`.
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
struct ShadingUniforms {
    radiance: [[f32; 4]; 25],
}

#[derive(Debug)]
pub(super) struct PhantomPass {
    pipeline: wgpu::RenderPipeline,
    shading: wgpu::BindGroup,
    /// `Shading`, whose radiance a live environment capture rewrites.
    shading_buffer: wgpu::Buffer,
    /// The phantoms' draw into their depth too, in a scene that keys.
    with_depth: Option<wgpu::RenderPipeline>,
    /// The phantoms' triangles, when the scene has phantoms.
    mesh: Option<PhantomMesh>,
    /// The people's draw, in a scene that keys and has lights: without the phantoms' depth,
    /// and (where the scene has phantoms) tested against it.
    people: Option<wgpu::RenderPipeline>,
    people_with_depth: Option<wgpu::RenderPipeline>,
}

#[derive(Debug)]
struct PhantomMesh {
    vertices: wgpu::Buffer,
    indices: wgpu::Buffer,
    index_count: u32,
}

/// The people a view lights: the bind group of its lit cards
/// ([`ImposterPass::write_lit_cards`](super::imposter_pass::ImposterPass::write_lit_cards)) and
/// how many there are.
#[derive(Debug, Clone, Copy)]
pub(super) struct LitPeople<'v> {
    pub group: &'v wgpu::BindGroup,
    pub count: u32,
}

fn storage_init(device: &wgpu::Device, label: &str, data: &[f32]) -> wgpu::Buffer {
    device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some(label),
        contents: bytemuck::cast_slice(data),
        usage: wgpu::BufferUsages::STORAGE,
    })
}

/// The phantoms' depth as the people's lit cards test it: a card's fragment passes where no
/// phantom is nearer.
fn depth_tested() -> wgpu::DepthStencilState {
    wgpu::DepthStencilState {
        format: DEPTH_FORMAT,
        depth_write_enabled: Some(false),
        depth_compare: Some(wgpu::CompareFunction::GreaterEqual),
        stencil: Default::default(),
        bias: Default::default(),
    }
}

/// What both of the pass's draws share: the module, its constants and the two targets.
struct DrawStages<'a> {
    module: &'a wgpu::ShaderModule,
    options: &'a wgpu::PipelineCompilationOptions<'a>,
    targets: &'a [Option<wgpu::ColorTargetState>],
}

impl DrawStages<'_> {
    /// A draw into both targets, with `depth` against the phantoms' depth or without a depth
    /// test (the video under a virtual surface is hidden by it anyway), and no culling (phantoms are seen from
    /// above or below alike, cards from either side), through the entry points
    /// `(vertex, fragment)`.
    fn pipeline(
        &self,
        device: &wgpu::Device,
        label: &str,
        layout: &wgpu::PipelineLayout,
        (vertex, fragment): (&str, &str),
        buffers: &[Option<wgpu::VertexBufferLayout<'_>>],
        depth: Option<wgpu::DepthStencilState>,
    ) -> wgpu::RenderPipeline {
        device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some(label),
            layout: Some(layout),
            vertex: wgpu::VertexState {
                module: self.module,
                entry_point: Some(vertex),
                compilation_options: self.options.clone(),
                buffers,
            },
            primitive: wgpu::PrimitiveState {
                topology: wgpu::PrimitiveTopology::TriangleList,
                cull_mode: None,
                ..Default::default()
            },
            depth_stencil: depth,
            multisample: Default::default(),
            fragment: Some(wgpu::FragmentState {
                module: self.module,
                entry_point: Some(fragment),
                compilation_options: self.options.clone(),
                targets: self.targets,
            }),
            multiview_mask: None,
            cache: None,
        })
    }
}

impl PhantomPass {
    /// The pass for `scene`'s phantoms and, where the scene keys (`keyed`: its users have
    /// real-depth targets), for their depth and for real people in virtual light; `None` when
    /// none of that has anything to do (no phantoms to give depth, shadow or light, and no
    /// direct light for people). `frame_layout` is the mesh pass's camera layout, which the
    /// draws share; `lights` the mesh pass's direct lights and shadow maps.
    pub fn new(
        device: &wgpu::Device,
        scene: &Scene,
        frame_layout: &wgpu::BindGroupLayout,
        lights: &LightsGpu,
        keyed: bool,
    ) -> Option<Self> {
        let env_shadows = scene
            .environment
            .as_ref()
            .filter(|env| env.phantom_shadows.len() == scene.phantoms.len());
        let phantoms =
            !scene.phantoms.is_empty() && (env_shadows.is_some() || lights.any() || keyed);
        let people = keyed && lights.any();
        if !phantoms && !people {
            return None;
        }
        // Per vertex: position, the phantom's albedo, the face's normal, and 1 where the shape
        // is closed (a box, whose faces are seen only from outside).
        let mut vertices: Vec<[f32; 10]> = Vec::new();
        let mut indices: Vec<u32> = Vec::new();
        for phantom in &scene.phantoms {
            let base = vertices.len() as u32;
            let a = phantom.albedo;
            let closed = if phantom.is_closed() { 1.0 } else { 0.0 };
            let mesh = phantom.mesh();
            vertices.extend(
                mesh.positions
                    .iter()
                    .zip(&mesh.normals)
                    .map(|(p, n)| [p[0], p[1], p[2], a[0], a[1], a[2], n[0], n[1], n[2], closed]),
            );
            indices.extend(mesh.indices.iter().map(|i| base + i));
        }
        // Bindings cannot be empty: one unused word without environment shadows.
        let (mut occluded, mut free) = (Vec::new(), Vec::new());
        let mut count = 0;
        let mut radiance = [[0.0f32; 4]; 25];
        if let Some(env) = env_shadows {
            for shadow in &env.phantom_shadows {
                occluded.extend_from_slice(&shadow.occluded.coefficients);
                free.extend_from_slice(&shadow.free.coefficients);
            }
            radiance = super::scene_pass::radiance_uniforms(&env.radiance);
            count = mrdome_model::sh::basis::coefficient_count(env.order) as u32;
        } else {
            occluded.push(0.0);
            free.push(0.0);
        }
        let uniforms = ShadingUniforms { radiance };
        let uniform_buffer = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("phantom shading"),
            contents: bytemuck::bytes_of(&uniforms),
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        });
        let storage_entry = |binding| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::VERTEX,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Storage { read_only: true },
                has_dynamic_offset: false,
                min_binding_size: NonZeroU64::new(4),
            },
            count: None,
        };
        let [l3, l4, l5] = LightsGpu::layout_entries();
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("phantom shading"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::VERTEX,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: false,
                        min_binding_size: NonZeroU64::new(size_of::<ShadingUniforms>() as u64),
                    },
                    count: None,
                },
                storage_entry(1),
                storage_entry(2),
                l3,
                l4,
                l5,
            ],
        });
        let occluded = storage_init(device, "phantom transfer, occluded", &occluded);
        let free = storage_init(device, "phantom transfer, free", &free);
        let [e3, e4, e5] = lights.entries();
        let shading = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("phantom shading"),
            layout: &layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: uniform_buffer.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: occluded.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 2,
                    resource: free.as_entire_binding(),
                },
                e3,
                e4,
                e5,
            ],
        });
        let module = super::shader_module(device, "phantom.wgsl", mrdome_shaders::PHANTOM);
        let pipeline_layout = super::pipeline_layout(device, "phantom", &[frame_layout, &layout]);
        let [light_count, grid, shadows] = lights.constants();
        let constants = [
            ("TRANSFER_COUNT", f64::from(count)),
            light_count,
            grid,
            shadows,
        ];
        let options = wgpu::PipelineCompilationOptions {
            constants: &constants,
            ..Default::default()
        };
        let attributes =
            wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3, 2 => Float32x3, 3 => Float32];
        let target = Some(wgpu::ColorTargetState {
            format: SHADOW_FORMAT,
            blend: None,
            write_mask: wgpu::ColorWrites::ALL,
        });
        let targets = [target.clone(), target];
        let vertex_layout = [Some(wgpu::VertexBufferLayout {
            array_stride: 40,
            step_mode: wgpu::VertexStepMode::Vertex,
            attributes: &attributes,
        })];
        let draw = DrawStages {
            module: &module,
            options: &options,
            targets: &targets,
        };
        let pipeline = draw.pipeline(
            device,
            "phantom",
            &pipeline_layout,
            ("vs_main", "fs_main"),
            &vertex_layout,
            None,
        );
        let with_depth = (keyed && phantoms).then(|| {
            draw.pipeline(
                device,
                "phantom with depth",
                &pipeline_layout,
                ("vs_main", "fs_main"),
                &vertex_layout,
                Some(super::scene_pass::nearest_wins()),
            )
        });
        let mesh = (!indices.is_empty()).then(|| PhantomMesh {
            vertices: device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("phantom vertices"),
                contents: bytemuck::cast_slice(&vertices),
                usage: wgpu::BufferUsages::VERTEX,
            }),
            indices: device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("phantom indices"),
                contents: bytemuck::cast_slice(&indices),
                usage: wgpu::BufferUsages::INDEX,
            }),
            index_count: indices.len() as u32,
        });
        let lit_layout = super::imposter_pass::lit_cards_layout(device);
        let people_layout = super::pipeline_layout(
            device,
            "people in virtual light",
            &[frame_layout, &layout, &lit_layout],
        );
        let people_draw = |label, depth| {
            draw.pipeline(
                device,
                label,
                &people_layout,
                ("vs_person", "fs_person"),
                &[],
                depth,
            )
        };
        let people_with_depth = (people && with_depth.is_some()).then(|| {
            people_draw(
                "people in virtual light, behind phantoms",
                Some(depth_tested()),
            )
        });
        let people = people.then(|| people_draw("people in virtual light", None));
        Some(Self {
            pipeline,
            shading,
            shading_buffer: uniform_buffer,
            with_depth,
            mesh,
            people,
            people_with_depth,
        })
    }

    /// Shadows every later frame in the light of these radiance coefficients (a live capture).
    pub fn set_radiance(&self, queue: &wgpu::Queue, radiance: &[[f64; 3]]) {
        let radiance = super::scene_pass::radiance_uniforms(radiance);
        let offset = std::mem::offset_of!(ShadingUniforms, radiance) as u64;
        queue.write_buffer(&self.shading_buffer, offset, bytemuck::bytes_of(&radiance));
    }

    /// Whether this pass was built to light people too.
    pub fn lights_people(&self) -> bool {
        self.people.is_some()
    }

    /// Records the draw into `target` (the shadow ratio, cleared to "no phantom, no shadow"
    /// first) and `light` (the virtual lights' light, cleared to none), rasterising only inside
    /// `scissor`: the phantoms (into `depth` too, when given), then `people`'s cards over them
    /// (tested against `depth`, when given); `frame` is the user's mesh-pass camera bind group.
    fn draw(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        (target, light): (&wgpu::TextureView, &wgpu::TextureView),
        frame: &wgpu::BindGroup,
        scissor: PixelRect,
        people: Option<LitPeople<'_>>,
        depth: Option<&wgpu::TextureView>,
    ) {
        let attachment = |view, clear| {
            Some(wgpu::RenderPassColorAttachment {
                view,
                depth_slice: None,
                resolve_target: None,
                ops: wgpu::Operations {
                    load: wgpu::LoadOp::Clear(clear),
                    store: wgpu::StoreOp::Store,
                },
            })
        };
        let no_shadow = wgpu::Color {
            r: 1.0,
            g: 1.0,
            b: 1.0,
            a: 0.0,
        };
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("phantoms"),
            color_attachments: &[
                attachment(target, no_shadow),
                attachment(light, wgpu::Color::TRANSPARENT),
            ],
            depth_stencil_attachment: depth.map(|view| wgpu::RenderPassDepthStencilAttachment {
                view,
                depth_ops: Some(wgpu::Operations {
                    // Reversed Z: 0 is "no phantom here".
                    load: wgpu::LoadOp::Clear(0.0),
                    store: wgpu::StoreOp::Store,
                }),
                stencil_ops: None,
            }),
            timestamp_writes: None,
            occlusion_query_set: None,
            multiview_mask: None,
        });
        pass.set_scissor_rect(scissor.x, scissor.y, scissor.width, scissor.height);
        pass.set_bind_group(0, frame, &[]);
        pass.set_bind_group(1, &self.shading, &[]);
        let (phantoms, lit) = match depth {
            Some(_) => (self.with_depth.as_ref(), self.people_with_depth.as_ref()),
            None => (Some(&self.pipeline), self.people.as_ref()),
        };
        if let (Some(mesh), Some(pipeline)) = (&self.mesh, phantoms) {
            pass.set_pipeline(pipeline);
            pass.set_vertex_buffer(0, mesh.vertices.slice(..));
            pass.set_index_buffer(mesh.indices.slice(..), wgpu::IndexFormat::Uint32);
            pass.draw_indexed(0..mesh.index_count, 0, 0..1);
        }
        if let (Some(pipeline), Some(people)) = (lit, people) {
            pass.set_pipeline(pipeline);
            pass.set_bind_group(2, people.group, &[]);
            pass.draw(0..6, 0..people.count);
        }
    }
}

/// One view's phantom targets and its mesh-pass camera.
#[derive(Debug, Clone, Copy)]
pub(super) struct PhantomView<'v> {
    /// The shadow ratio the composite applies to the real surfaces.
    pub shadow: &'v Target,
    /// The virtual lights' light on them.
    pub light: &'v Target,
    pub frame: &'v wgpu::BindGroup,
    /// The people this view lights, when its plan lights them.
    pub people: Option<LitPeople<'v>>,
    /// The view's phantom depth, where the scene has phantoms and keys.
    pub depth: Option<&'v wgpu::TextureView>,
}

impl Pass for PhantomPass {
    type View<'v> = PhantomView<'v>;

    fn record(
        &mut self,
        encoder: &mut wgpu::CommandEncoder,
        plan: &ViewPlan,
        view: PhantomView<'_>,
    ) {
        let people = view.people.filter(|_| plan.lights_people);
        let depth = view.depth.filter(|_| plan.phantom_depth);
        if let (true, Some(rect)) = (
            plan.phantoms == Phantoms::Drawn || people.is_some(),
            plan.render.drawn(),
        ) {
            self.draw(
                encoder,
                (&view.shadow.view, &view.light.view),
                view.frame,
                rect,
                people,
                depth,
            );
        }
    }
}
