//! People in a fisheye camera's frame (`shaders/src/warp_people.wgsl`): the depths that let a
//! virtual surface nearer than a real person cover them, made through the lens.
//!
//! A pinhole view rasterises people's cards into its real depth, which the composite compares
//! with the mesh pass's depth (`imposter_pass`). A fisheye camera's view has neither through a
//! pinhole, so after the warp two full-frame depth-only draws make them from its faces and
//! taps: the meshes' depth (each pixel's nearest face texel, made a distance along its ray)
//! into the view's scene depth, and the nearest card along each pixel's ray, alpha-tested
//! against its atlas layer, into its real depth. Both hold NEAR / distance, so the composite's
//! comparison and the colour statistics' reference region (which leaves people out) read
//! them as a pinhole view's. Both draw only inside the rectangle the cards' outlines land in
//! through the lens ([`cards_rect`]): the composite compares the meshes' depth only where a
//! card is, and everything outside stays cleared (nothing).

use mrdome_protocol::Pose;

use super::frame::{Imposter, MAX_CARDS};
use super::imposter_pass::{ATLAS_LAYERS, CardGpu};
use super::projection::PixelRect;
use super::scene_pass::DEPTH_FORMAT;

/// Points taken along each edge of a card to bound its image through a lens.
const EDGE_SAMPLES: u32 = 16;
/// Pixels added about that bound: a lens bends an edge between its samples.
const RECT_MARGIN_PX: f64 = 2.0;

/// The pixels `cards` can cover in `pose`'s frame of `width` x `height` (a fisheye or a
/// pinhole): the bounds of their outlines' images, sampled along each edge, and a margin;
/// the whole frame where any sample is out of view (a card across the rim, or behind), since
/// the outline's image then bounds nothing; `None` where there are no cards.
pub(super) fn cards_rect(
    pose: &Pose,
    cards: &[Imposter],
    (width, height): (u32, u32),
) -> Option<PixelRect> {
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for imposter in cards {
        let card = &imposter.card;
        for i in 0..EDGE_SAMPLES {
            let s = f64::from(i) / f64::from(EDGE_SAMPLES);
            for (u, v) in [(s, 0.0), (1.0, s), (1.0 - s, 1.0), (0.0, 1.0 - s)] {
                let Some(pixel) = pose.project(card.point(u, v)) else {
                    return Some(PixelRect::full(width, height));
                };
                for c in 0..2 {
                    lo[c] = lo[c].min(pixel[c]);
                    hi[c] = hi[c].max(pixel[c]);
                }
            }
        }
    }
    if cards.is_empty() {
        return None;
    }
    let clamp = |v: f64, n: u32| v.clamp(0.0, f64::from(n)) as u32;
    let (x0, y0) = (
        clamp((lo[0] - RECT_MARGIN_PX).floor(), width),
        clamp((lo[1] - RECT_MARGIN_PX).floor(), height),
    );
    let (x1, y1) = (
        clamp((hi[0] + RECT_MARGIN_PX).ceil(), width),
        clamp((hi[1] + RECT_MARGIN_PX).ceil(), height),
    );
    (x1 > x0 && y1 > y0).then_some(PixelRect {
        x: x0,
        y: y0,
        width: x1 - x0,
        height: y1 - y0,
    })
}

/// Faces a fisheye camera has at most (`MAX_FACES` in the shader).
const MAX_FACES: usize = 6;
// The shader's card array is the pinhole draw's.
const _: () = assert!(MAX_CARDS == 16);

/// `FaceRays` of `warp_people.wgsl`.
#[derive(Debug, Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
struct FaceRays {
    base: [f32; 4],
    per_u: [f32; 4],
    per_v: [f32; 4],
}

/// `Params` of `warp_people.wgsl`.
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
struct Params {
    size: [u32; 2],
    face: u32,
    drawn: u32,
    card_count: u32,
    _pad: [u32; 3],
    origin: [f32; 4],
    faces: [FaceRays; MAX_FACES],
    cards: [CardGpu; MAX_CARDS],
}

/// The two pipelines and their layout, made once per device.
#[derive(Debug)]
pub(super) struct WarpPeoplePass {
    meshes: wgpu::RenderPipeline,
    cards: wgpu::RenderPipeline,
    layout: wgpu::BindGroupLayout,
}

/// What one frame's people draws read and write.
#[derive(Debug, Clone, Copy)]
pub(super) struct WarpPeopleView<'a> {
    pub targets: &'a WarpPeopleTargets,
    /// The camera's pose.
    pub pose: &'a Pose,
    /// Its faces' poses, in slot order.
    pub faces: &'a [Pose],
    /// Its faces' mesh depths, in slot order.
    pub face_depths: &'a [&'a wgpu::Texture],
    /// The face slots drawn this frame, a bit a slot.
    pub drawn: u32,
    /// The people's cards, turned toward the camera.
    pub imposters: &'a [Imposter],
    /// The camera's scene depth and real depth, which the draws write.
    pub scene_depth: &'a wgpu::TextureView,
    pub real_depth: &'a wgpu::TextureView,
}

/// One fisheye camera's people draws: its params, the faces' depth layers and the bind group.
#[derive(Debug)]
pub(super) struct WarpPeopleTargets {
    params: wgpu::Buffer,
    depths: wgpu::Texture,
    bind_group: wgpu::BindGroup,
    size: (u32, u32),
    side: u32,
}

impl WarpPeopleTargets {
    /// Bytes of GPU memory it holds.
    pub fn gpu_bytes(&self) -> u64 {
        self.params.size() + super::wgpu_util::texture_bytes(&self.depths)
    }
}

impl WarpPeoplePass {
    pub fn new(device: &wgpu::Device) -> Self {
        let fragment = wgpu::ShaderStages::FRAGMENT;
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("fisheye people"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: fragment,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: false,
                        min_binding_size: std::num::NonZeroU64::new(size_of::<Params>() as u64),
                    },
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 1,
                    visibility: fragment,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Storage { read_only: true },
                        has_dynamic_offset: false,
                        min_binding_size: std::num::NonZeroU64::new(8),
                    },
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 2,
                    visibility: fragment,
                    ty: wgpu::BindingType::Texture {
                        sample_type: wgpu::TextureSampleType::Depth,
                        view_dimension: wgpu::TextureViewDimension::D2Array,
                        multisampled: false,
                    },
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 3,
                    visibility: fragment,
                    ty: wgpu::BindingType::Texture {
                        sample_type: wgpu::TextureSampleType::Float { filterable: false },
                        view_dimension: wgpu::TextureViewDimension::D2Array,
                        multisampled: false,
                    },
                    count: None,
                },
            ],
        });
        let module = super::shader_module(device, "warp_people.wgsl", mrdome_shaders::WARP_PEOPLE);
        let pipeline_layout = super::pipeline_layout(device, "fisheye people", &[&layout]);
        let pipeline = |label, entry_point| {
            device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some(label),
                layout: Some(&pipeline_layout),
                vertex: wgpu::VertexState {
                    module: &module,
                    entry_point: Some("vs_main"),
                    compilation_options: Default::default(),
                    buffers: &[],
                },
                primitive: wgpu::PrimitiveState::default(),
                depth_stencil: Some(wgpu::DepthStencilState {
                    format: DEPTH_FORMAT,
                    depth_write_enabled: Some(true),
                    depth_compare: Some(wgpu::CompareFunction::Always),
                    stencil: Default::default(),
                    bias: Default::default(),
                }),
                multisample: Default::default(),
                fragment: Some(wgpu::FragmentState {
                    module: &module,
                    entry_point: Some(entry_point),
                    compilation_options: Default::default(),
                    targets: &[],
                }),
                multiview_mask: None,
                cache: None,
            })
        };
        Self {
            meshes: pipeline("fisheye meshes' depth", "fs_meshes"),
            cards: pipeline("fisheye people's depth", "fs_cards"),
            layout,
        }
    }

    /// The draws of one fisheye camera: `taps` its lens's taps over `size`, `side` its faces'
    /// side (border included), `faces` of them at most, `atlas` the imposter atlas.
    pub fn targets(
        &self,
        device: &wgpu::Device,
        taps: &wgpu::Buffer,
        atlas: &wgpu::TextureView,
        size: (u32, u32),
        side: u32,
        faces: usize,
    ) -> WarpPeopleTargets {
        let params = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("fisheye people params"),
            size: size_of::<Params>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let depths = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("fisheye face depths"),
            size: wgpu::Extent3d {
                width: side,
                height: side,
                depth_or_array_layers: faces.clamp(1, MAX_FACES) as u32,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: DEPTH_FORMAT,
            usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
            view_formats: &[],
        });
        let depths_view = depths.create_view(&wgpu::TextureViewDescriptor {
            dimension: Some(wgpu::TextureViewDimension::D2Array),
            ..Default::default()
        });
        let entry = |binding, resource| wgpu::BindGroupEntry { binding, resource };
        let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("fisheye people"),
            layout: &self.layout,
            entries: &[
                entry(0, params.as_entire_binding()),
                entry(1, taps.as_entire_binding()),
                entry(2, wgpu::BindingResource::TextureView(&depths_view)),
                entry(3, wgpu::BindingResource::TextureView(atlas)),
            ],
        });
        WarpPeopleTargets {
            params,
            depths,
            bind_group,
            size,
            side,
        }
    }

    /// Records the faces' depths copied into their layers, then both draws: the meshes' depth
    /// into `view.scene_depth` and the people's into `view.real_depth`, each cleared to 0
    /// (nothing) first.
    pub fn record(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        queue: &wgpu::Queue,
        view: &WarpPeopleView<'_>,
    ) {
        let targets = view.targets;
        let side = targets.side;
        let mut faces = [FaceRays::default(); MAX_FACES];
        for (slot, (pose, rays)) in view.faces.iter().zip(&mut faces).enumerate() {
            let [_, base, per_u, per_v] = super::color_stats::pixel_rays(pose);
            *rays = FaceRays { base, per_u, per_v };
            if view.drawn >> slot & 1 == 0 {
                continue;
            }
            if let Some(depth) = view.face_depths.get(slot) {
                encoder.copy_texture_to_texture(
                    depth.as_image_copy(),
                    wgpu::TexelCopyTextureInfo {
                        texture: &targets.depths,
                        mip_level: 0,
                        origin: wgpu::Origin3d {
                            x: 0,
                            y: 0,
                            z: slot as u32,
                        },
                        aspect: wgpu::TextureAspect::All,
                    },
                    wgpu::Extent3d {
                        width: side,
                        height: side,
                        depth_or_array_layers: 1,
                    },
                );
            }
        }
        let drawn: Vec<Imposter> = view
            .imposters
            .iter()
            .filter(|c| c.layer < ATLAS_LAYERS)
            .take(MAX_CARDS)
            .copied()
            .collect();
        let mut cards = [CardGpu::default(); MAX_CARDS];
        for (slot, imposter) in cards.iter_mut().zip(&drawn) {
            *slot = CardGpu::new(imposter);
        }
        let card_count = drawn.len() as u32;
        let rect = cards_rect(view.pose, &drawn, targets.size);
        let [x, y, z] = view.pose.position;
        let params = Params {
            size: [targets.size.0, targets.size.1],
            face: side,
            drawn: view.drawn,
            card_count,
            _pad: [0; 3],
            origin: [x, y, z, 0.0],
            faces,
            cards,
        };
        queue.write_buffer(&targets.params, 0, bytemuck::bytes_of(&params));
        for (pipeline, depth, label) in [
            (&self.meshes, view.scene_depth, "fisheye meshes' depth"),
            (&self.cards, view.real_depth, "fisheye people's depth"),
        ] {
            let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some(label),
                color_attachments: &[],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: depth,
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
            // Cleared everywhere; drawn where the cards can be.
            let Some(rect) = rect else { continue };
            pass.set_scissor_rect(rect.x, rect.y, rect.width, rect.height);
            pass.set_pipeline(pipeline);
            pass.set_bind_group(0, &targets.bind_group, &[]);
            pass.draw(0..3, 0..1);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mrdome_model::imposter::Card;
    use mrdome_protocol::Intrinsics;

    /// The bound holds every pixel whose ray the f64 model puts on the card, and no more
    /// than the margin beyond them; a card behind the camera takes the whole frame.
    #[test]
    fn a_cards_rect_bounds_its_image_through_the_lens() {
        let (w, h) = (240, 200);
        let ahead = Pose::look_at(
            [0.0, 1.5, 0.0],
            [0.3, 1.3, -1.0],
            Intrinsics::from_vertical_fov(8, 8, 60.0),
        )
        .expect("pose");
        let pose = crate::fisheye::tests::with_lens(ahead, w, h, 160.0, None);
        let card = Card::facing([1.2, 1.6, -2.0], 0.0, [0.0, 1.5, 0.0]);
        let person = [Imposter { card, layer: 0 }];
        let rect = cards_rect(&pose, &person, (w, h)).expect("a rect");
        assert!(!rect.is_full(w, h), "{rect:?}");
        let origin = pose.position.map(f64::from);
        let [tl, tr, _, bl] = card.corners();
        let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
        let sub = |a: [f64; 3], b: [f64; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
        let (across, down) = (sub(tr, tl), sub(bl, tl));
        let (mut on, mut lo, mut hi) = (0, [u32::MAX; 2], [0u32; 2]);
        for y in 0..h {
            for x in 0..w {
                let Some(dir) = pose.pixel_ray([f64::from(x) + 0.5, f64::from(y) + 0.5]) else {
                    continue;
                };
                let t = dot(card.normal(), sub(tl, origin)) / dot(card.normal(), dir);
                let p = [0, 1, 2].map(|i| origin[i] + t * dir[i] - tl[i]);
                let (u, v) = (
                    dot(p, across) / dot(across, across),
                    dot(p, down) / dot(down, down),
                );
                if t > 0.0 && (0.0..=1.0).contains(&u) && (0.0..=1.0).contains(&v) {
                    on += 1;
                    assert!(
                        (rect.x..rect.x + rect.width).contains(&x)
                            && (rect.y..rect.y + rect.height).contains(&y),
                        "pixel ({x}, {y}) on the card is outside {rect:?}"
                    );
                    lo = [lo[0].min(x), lo[1].min(y)];
                    hi = [hi[0].max(x), hi[1].max(y)];
                }
            }
        }
        assert!(on > 200, "{on} pixels on the card");
        let slack = 2 + RECT_MARGIN_PX as u32 + 1;
        assert!(
            rect.x + slack >= lo[0]
                && rect.y + slack >= lo[1]
                && rect.x + rect.width <= hi[0] + 1 + slack
                && rect.y + rect.height <= hi[1] + 1 + slack,
            "{rect:?} against the card's pixels {lo:?} to {hi:?}"
        );
        let behind = Card::facing([0.0, 1.6, 3.0], 0.0, [0.0, 1.5, 0.0]);
        let rect = cards_rect(
            &pose,
            &[Imposter {
                card: behind,
                layer: 0,
            }],
            (w, h),
        );
        assert_eq!(rect, Some(PixelRect::full(w, h)));
        assert_eq!(cards_rect(&pose, &[], (w, h)), None);
    }
}
