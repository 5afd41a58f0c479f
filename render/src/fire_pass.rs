//! The fire's flames on the GPU (`shaders/src/fire.wgsl`): one instanced draw of upright sprites
//! into the mesh pass's colour target, after the meshes, additive and depth-tested against
//! them. The particles are uploaded once per frame time (every user's view of that moment
//! shares them); the fire's light goes through the direct lights (`lights`).

use super::pass::Pass;
use super::plan::ViewPlan;
use super::projection::PixelRect;
use super::scene_pass::{COLOR_FORMAT, DEPTH_FORMAT, SceneTargets};
use mrdome_model::fire::Particle;

/// Per instance: centre and half-size, emission.
#[derive(Debug, Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
struct Instance {
    centre: [f32; 4],
    emission: [f32; 4],
}

#[derive(Debug)]
pub(super) struct FirePass {
    pipeline: wgpu::RenderPipeline,
    instances: wgpu::Buffer,
    count: u32,
}

impl FirePass {
    /// The pass for up to `particles` particles; `frame_layout` is the mesh pass's camera layout.
    pub fn new(
        device: &wgpu::Device,
        frame_layout: &wgpu::BindGroupLayout,
        particles: usize,
    ) -> Self {
        let module = super::shader_module(device, "fire.wgsl", mrdome_shaders::FIRE);
        let layout = super::pipeline_layout(device, "fire", &[frame_layout]);
        let attributes = wgpu::vertex_attr_array![0 => Float32x4, 1 => Float32x4];
        let additive = wgpu::BlendComponent {
            src_factor: wgpu::BlendFactor::One,
            dst_factor: wgpu::BlendFactor::One,
            operation: wgpu::BlendOperation::Add,
        };
        let pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("fire"),
            layout: Some(&layout),
            vertex: wgpu::VertexState {
                module: &module,
                entry_point: Some("vs_main"),
                compilation_options: Default::default(),
                buffers: &[Some(wgpu::VertexBufferLayout {
                    array_stride: size_of::<Instance>() as u64,
                    step_mode: wgpu::VertexStepMode::Instance,
                    attributes: &attributes,
                })],
            },
            primitive: wgpu::PrimitiveState {
                topology: wgpu::PrimitiveTopology::TriangleList,
                cull_mode: None,
                ..Default::default()
            },
            depth_stencil: Some(wgpu::DepthStencilState {
                format: DEPTH_FORMAT,
                depth_write_enabled: Some(false),
                // Reversed-Z, as the mesh pass.
                depth_compare: Some(wgpu::CompareFunction::Greater),
                stencil: Default::default(),
                bias: Default::default(),
            }),
            multisample: Default::default(),
            fragment: Some(wgpu::FragmentState {
                module: &module,
                entry_point: Some("fs_main"),
                compilation_options: Default::default(),
                targets: &[Some(wgpu::ColorTargetState {
                    format: COLOR_FORMAT,
                    blend: Some(wgpu::BlendState {
                        color: additive,
                        alpha: additive,
                    }),
                    write_mask: wgpu::ColorWrites::ALL,
                })],
            }),
            multiview_mask: None,
            cache: None,
        });
        let instances = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("fire particles"),
            size: (size_of::<Instance>() * particles.max(1)) as u64,
            usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        Self {
            pipeline,
            instances,
            count: 0,
        }
    }

    /// Uploads the particles of this moment for the next frames.
    pub fn set_particles(&mut self, queue: &wgpu::Queue, particles: &[Particle]) {
        let f = |v: f64| v as f32;
        let data: Vec<Instance> = particles
            .iter()
            .map(|p| Instance {
                centre: [
                    f(p.position[0]),
                    f(p.position[1]),
                    f(p.position[2]),
                    f(p.size),
                ],
                emission: [f(p.emission[0]), f(p.emission[1]), f(p.emission[2]), 0.0],
            })
            .collect();
        let capacity = (self.instances.size() as usize) / size_of::<Instance>();
        let n = data.len().min(capacity);
        queue.write_buffer(&self.instances, 0, bytemuck::cast_slice(&data[..n]));
        self.count = n as u32;
    }

    /// Draws the flames over what the mesh pass left in `colour` and `depth` (both loaded).
    fn draw(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        colour: &wgpu::TextureView,
        depth: &wgpu::TextureView,
        frame: &wgpu::BindGroup,
        scissor: PixelRect,
    ) {
        if self.count == 0 {
            return;
        }
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("fire"),
            color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                view: colour,
                depth_slice: None,
                resolve_target: None,
                ops: wgpu::Operations {
                    load: wgpu::LoadOp::Load,
                    store: wgpu::StoreOp::Store,
                },
            })],
            depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                view: depth,
                depth_ops: Some(wgpu::Operations {
                    load: wgpu::LoadOp::Load,
                    store: wgpu::StoreOp::Store,
                }),
                stencil_ops: None,
            }),
            timestamp_writes: None,
            occlusion_query_set: None,
            multiview_mask: None,
        });
        pass.set_scissor_rect(scissor.x, scissor.y, scissor.width, scissor.height);
        pass.set_pipeline(&self.pipeline);
        pass.set_bind_group(0, frame, &[]);
        pass.set_vertex_buffer(0, self.instances.slice(..));
        pass.draw(0..6, 0..self.count);
    }
}

impl Pass for FirePass {
    /// The mesh pass's attachments and camera: the flames draw over the meshes.
    type View<'v> = &'v SceneTargets;

    fn record(&mut self, encoder: &mut wgpu::CommandEncoder, plan: &ViewPlan, view: &SceneTargets) {
        if let Some(rect) = plan.render.drawn() {
            self.draw(
                encoder,
                &view.colour.view,
                &view.depth.view,
                &view.frame,
                rect,
            );
        }
    }
}
