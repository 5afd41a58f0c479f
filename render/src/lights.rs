//! Direct lights on the GPU (`shaders/src/lights.wgsl`, appended to the mesh pass and the
//! phantoms): the `Lights` uniform and the shadow maps, shared by every user.
//!
//! Shadow maps depend on the lights, the meshes and the people, not on who looks, so a layer
//! is drawn only when what it would hold changed since it was last drawn (its matrix: the
//! light moved; its cards: someone moved, or a silhouette was captured), in that frame's
//! command buffer before the mesh pass; every other frame only reads them. Each shadowed
//! directional light gets an orthographic map fitted to the world bounds of everything that
//! casts or receives (meshes, phantoms and, for virtual lights, the people), spots a
//! perspective map and point lights a cube of six. The meshes are drawn from `shadow.wgsl`;
//! for a virtual light the people's imposter cards are drawn too, each turned toward that
//! light and alpha-tested against its silhouette (`imposter.wgsl`), so a real person blocks
//! virtual light, and so are the phantoms' own triangles, so a real table blocks it too. A real
//! light's maps hold the meshes only: a real person's or a real table's shadow in real light is
//! already in the video. Both draws use the same slope-scaled depth bias; the
//! receivers add a normal offset of one and a half texels (`lights.wgsl`).

use std::num::NonZeroU64;
use std::time::Instant;

use glam::{DMat4, DVec3};

use super::frame::{Imposter, MAX_CARDS};
use super::shadow_layer::{
    LAYER_BINDING_BYTES, LAYER_STRIDE, SHADOW_FORMAT, caster_depth_state, layer_layout,
};
use mrdome_model::lights::{
    DirectLight, Emitter, MAX_LIGHTS, MAX_SHADOW_LAYERS, MIN_LIGHT_DISTANCE_M, ShadowSettings,
    cone_inverse_width, shadow_layers,
};
use mrdome_model::scene::Aabb;

/// Receivers move along their normal by this many shadow-map texels before the lookup.
const NORMAL_OFFSET_TEXELS: f64 = 1.5;

/// `DirectLight` of `lights.wgsl`.
#[derive(Debug, Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
struct LightUniform {
    radiance: [f32; 4],
    vector: [f32; 4],
    shadow: [f32; 4],
    spot: [f32; 4],
    cone: [f32; 4],
}

/// `Lights` of `lights.wgsl`.
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
struct LightsUniform {
    counts: [f32; 4],
    lights: [LightUniform; MAX_LIGHTS],
    shadow_from_world: [[[f32; 4]; 4]; MAX_SHADOW_LAYERS],
}

/// Nearest distance a point or spot light's shadow map sees, metres.
const SHADOW_NEAR_M: f64 = 0.02;

/// The lights' uniform, shadow maps and the pipeline that draws them.
#[derive(Debug)]
pub(super) struct LightsGpu {
    buffer: wgpu::Buffer,
    array_view: wgpu::TextureView,
    layer_views: Vec<wgpu::TextureView>,
    sampler: wgpu::Sampler,
    caster_pipeline: wgpu::RenderPipeline,
    layer_matrices: wgpu::Buffer,
    layer_group: wgpu::BindGroup,
    settings: ShadowSettings,
    /// Everything that casts or receives, for fitting the maps.
    bounds: Aabb,
    /// Each caster's bounds (the meshes): a point or spot light none of them (and none of the
    /// people, for a virtual light) reaches gets no shadow map drawn and no lookups.
    casters: Vec<Aabb>,
    /// The lights drawn now; their count is fixed by the pipelines.
    lights: Vec<DirectLight>,
    /// The people the maps show.
    people: PeopleState,
    /// What each layer held when it was last drawn.
    drawn: Vec<Option<LayerContent>>,
    /// Set when the lights or the people changed: the next frame uploads the lights and
    /// redraws the layers whose content changed.
    stale: bool,
    /// The atlas layers (bit i: layer i) captured since the maps were drawn: map layers
    /// holding their cards redraw.
    recaptured: u64,
}

/// The people as the shadow maps take them.
#[derive(Debug, Default)]
struct PeopleState {
    /// Cards in any orientation (each light turns them toward itself).
    cards: Vec<Imposter>,
    /// When `cards` last changed; changes closer together than the settings' `people_hz`
    /// wait for a later frame.
    changed_at: Option<Instant>,
    /// Atlas layers captured that the maps do not show yet (bit i: layer i).
    captured: u64,
}

/// Lights the pipelines were not built for: (lights, shadow maps) built and given.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error(
    "the pipelines draw {} lights with {} shadow maps, got {} with {}",
    built.0, built.1, given.0, given.1
)]
pub struct OtherShape {
    pub built: (usize, usize),
    pub given: (usize, usize),
}

/// What one shadow-map layer holds: every mesh seen through `matrix`, and `cards` (people,
/// turned toward the layer's light).
#[derive(Debug, Clone, PartialEq)]
pub(super) struct LayerContent {
    pub matrix: [[f32; 4]; 4],
    pub cards: Vec<Imposter>,
    /// Whether the phantoms cast into it: the layer is a virtual light's (a real light's
    /// shadows of real things are in the video already).
    pub phantoms: bool,
}

/// What a shadow-map layer's pass draws: the meshes, the phantoms (virtual lights' layers), and
/// the people's cards (virtual lights' layers that hold any).
#[derive(Debug)]
pub struct Casters<M, P, C> {
    pub meshes: M,
    pub phantoms: P,
    pub cards: C,
}

/// The matrix that maps `bounds` into the orthographic clip volume of a light shining from
/// `toward`: x and y in [-1, 1] across the bounds, depth 0 at the side nearest the light to 1
/// at the far side, the depth range stretched to take in `in_depth` too (casters that only
/// need to be between the light and the bounds).
pub(crate) fn directional_shadow_matrix(
    toward: [f64; 3],
    bounds: &Aabb,
    in_depth: &[Aabb],
) -> DMat4 {
    let back = DVec3::from(toward).normalize_or(DVec3::Y);
    let helper = if back.y.abs() < 0.9 {
        DVec3::Y
    } else {
        DVec3::X
    };
    let right = helper.cross(back).normalize();
    let up = back.cross(right);
    let mut lo = DVec3::splat(f64::INFINITY);
    let mut hi = DVec3::splat(f64::NEG_INFINITY);
    for corner in bounds.corners().map(DVec3::from) {
        let p = DVec3::new(corner.dot(right), corner.dot(up), corner.dot(back));
        lo = lo.min(p);
        hi = hi.max(p);
    }
    for corner in in_depth.iter().flat_map(|b| b.corners()).map(DVec3::from) {
        lo.z = lo.z.min(corner.dot(back));
        hi.z = hi.z.max(corner.dot(back));
    }
    // A margin keeps receivers at the bounds' faces inside the map after the normal offset.
    let margin = 0.02 * (hi - lo).max_element().max(1e-3);
    lo -= DVec3::splat(margin);
    hi += DVec3::splat(margin);
    let centre = (lo + hi) * 0.5;
    let half = ((hi - lo) * 0.5).max(DVec3::splat(1e-6));
    // Light space: x along right, y along up, depth increasing away from the light.
    let view = DMat4::from_cols(
        right.extend(0.0),
        up.extend(0.0),
        back.extend(0.0),
        glam::DVec4::W,
    )
    .transpose();
    let ortho = DMat4::from_cols(
        glam::DVec4::new(1.0 / half.x, 0.0, 0.0, 0.0),
        glam::DVec4::new(0.0, 1.0 / half.y, 0.0, 0.0),
        glam::DVec4::new(0.0, 0.0, -0.5 / half.z, 0.0),
        glam::DVec4::new(
            -centre.x / half.x,
            -centre.y / half.y,
            0.5 + 0.5 * centre.z / half.z,
            1.0,
        ),
    );
    ortho * view
}

impl LightsGpu {
    /// The lights' resources for `lights` (at most [`MAX_LIGHTS`], with at most
    /// [`MAX_SHADOW_LAYERS`] shadow maps in all), with maps fitted to `bounds`; `mesh_layout` is the
    /// mesh pass's per-mesh layout, which the caster draw shares.
    pub fn new(
        device: &wgpu::Device,
        lights: &[DirectLight],
        settings: ShadowSettings,
        bounds: Aabb,
        casters: Vec<Aabb>,
        mesh_layout: &wgpu::BindGroupLayout,
    ) -> Self {
        let layers = lights.iter().map(shadow_layers).sum::<usize>().max(1) as u32;
        let texture = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("shadow maps"),
            size: wgpu::Extent3d {
                width: settings.size,
                height: settings.size,
                depth_or_array_layers: layers,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: SHADOW_FORMAT,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::TEXTURE_BINDING,
            view_formats: &[],
        });
        let array_view = texture.create_view(&wgpu::TextureViewDescriptor {
            label: Some("shadow maps"),
            dimension: Some(wgpu::TextureViewDimension::D2Array),
            ..Default::default()
        });
        let layer_views = (0..layers)
            .map(|layer| {
                texture.create_view(&wgpu::TextureViewDescriptor {
                    label: Some("shadow map layer"),
                    dimension: Some(wgpu::TextureViewDimension::D2),
                    base_array_layer: layer,
                    array_layer_count: Some(1),
                    ..Default::default()
                })
            })
            .collect();
        let sampler = device.create_sampler(&wgpu::SamplerDescriptor {
            label: Some("shadow maps"),
            address_mode_u: wgpu::AddressMode::ClampToEdge,
            address_mode_v: wgpu::AddressMode::ClampToEdge,
            mag_filter: wgpu::FilterMode::Linear,
            min_filter: wgpu::FilterMode::Linear,
            compare: Some(wgpu::CompareFunction::LessEqual),
            ..Default::default()
        });
        let buffer = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("direct lights"),
            size: size_of::<LightsUniform>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let layer_matrices = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("shadow layer matrices"),
            size: LAYER_STRIDE * u64::from(layers),
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let layer_layout = layer_layout(device);
        let layer_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("shadow layer"),
            layout: &layer_layout,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                    buffer: &layer_matrices,
                    offset: 0,
                    size: NonZeroU64::new(LAYER_BINDING_BYTES),
                }),
            }],
        });
        let caster_pipeline = caster_pipeline(device, &layer_layout, mesh_layout);
        Self {
            buffer,
            array_view,
            layer_views,
            sampler,
            caster_pipeline,
            layer_matrices,
            layer_group,
            settings,
            bounds,
            casters,
            lights: lights.to_vec(),
            people: PeopleState::default(),
            drawn: vec![None; layers as usize],
            stale: true,
            recaptured: 0,
        }
    }

    /// Bindings 3 to 5 of group 1 in the shaders that append `lights.wgsl`.
    pub fn layout_entries() -> [wgpu::BindGroupLayoutEntry; 3] {
        let stages = wgpu::ShaderStages::VERTEX_FRAGMENT;
        [
            wgpu::BindGroupLayoutEntry {
                binding: 3,
                visibility: stages,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    has_dynamic_offset: false,
                    min_binding_size: NonZeroU64::new(size_of::<LightsUniform>() as u64),
                },
                count: None,
            },
            wgpu::BindGroupLayoutEntry {
                binding: 4,
                visibility: stages,
                ty: wgpu::BindingType::Texture {
                    sample_type: wgpu::TextureSampleType::Depth,
                    view_dimension: wgpu::TextureViewDimension::D2Array,
                    multisampled: false,
                },
                count: None,
            },
            wgpu::BindGroupLayoutEntry {
                binding: 5,
                visibility: stages,
                ty: wgpu::BindingType::Sampler(wgpu::SamplerBindingType::Comparison),
                count: None,
            },
        ]
    }

    /// The entries for bindings 3 to 5 of a group 1 built with [`Self::layout_entries`].
    pub fn entries(&self) -> [wgpu::BindGroupEntry<'_>; 3] {
        [
            wgpu::BindGroupEntry {
                binding: 3,
                resource: self.buffer.as_entire_binding(),
            },
            wgpu::BindGroupEntry {
                binding: 4,
                resource: wgpu::BindingResource::TextureView(&self.array_view),
            },
            wgpu::BindGroupEntry {
                binding: 5,
                resource: wgpu::BindingResource::Sampler(&self.sampler),
            },
        ]
    }

    /// Pipeline constants of the shaders that append `lights.wgsl`.
    pub fn constants(&self) -> [(&'static str, f64); 3] {
        let lights = &self.lights;
        let shadows = lights.iter().any(|l| shadow_layers(l) > 0);
        [
            ("LIGHT_COUNT", lights.len() as f64),
            ("SHADOW_GRID", f64::from(self.settings.pcf_grid)),
            ("SHADOWS", if shadows { 1.0 } else { 0.0 }),
        ]
    }

    /// Whether there are any direct lights (the phantoms then take their shadows and light).
    pub fn any(&self) -> bool {
        !self.lights.is_empty()
    }

    /// Whether any of the lights is virtual: only those light real people (a real light's
    /// light is in the video already).
    pub fn any_virtual(&self) -> bool {
        self.lights.iter().any(|l| !l.real)
    }

    /// Replaces the lights (the same number of them, the same ones shadowed: the pipelines
    /// are built for it); the next frame redraws the shadow maps of those that moved.
    ///
    /// # Errors
    /// [`OtherShape`] when the count or the shadowed set differs.
    pub fn set_lights(&mut self, lights: &[DirectLight]) -> Result<(), OtherShape> {
        let current = &mut self.lights;
        if !same_shape(current, lights) {
            let layers = |ls: &[DirectLight]| ls.iter().map(shadow_layers).sum::<usize>();
            return Err(OtherShape {
                built: (current.len(), layers(current)),
                given: (lights.len(), layers(lights)),
            });
        }
        // Unshadowed lights (a fire's, every frame) are an upload; a shadowed one that moved
        // changes its layers' matrices, which redraws them.
        current.clear();
        current.extend_from_slice(lights);
        self.stale = true;
        Ok(())
    }

    /// The people as shadow casters (cards in any orientation, at most [`MAX_CARDS`] used) at
    /// `now`; `captured` holds the atlas layers captured since the last call (bit i: layer i),
    /// whose cards' map layers redraw even where nobody moved. They take effect in the next
    /// frame, or, when the last change is less than `1 / people_hz` old, in the first frame
    /// after that (every frame brings the newest people). Nothing changes for scenes whose
    /// shadowed lights are all real.
    pub fn set_people(&mut self, people: &[Imposter], captured: u64, now: Instant) {
        let virtual_maps = self.lights.iter().any(|l| !l.real && shadow_layers(l) > 0);
        if !virtual_maps {
            return;
        }
        let people = &people[..people.len().min(MAX_CARDS)];
        let state = &mut self.people;
        // Only the captures of people casting here matter.
        let casting = people.iter().fold(0u64, |bits, p| {
            bits | 1u64.checked_shl(p.layer).unwrap_or(0)
        });
        state.captured |= captured & casting;
        if state.cards.as_slice() == people && state.captured == 0 {
            return;
        }
        // In f64 seconds: any rate, however small, is a comparison, never a panic.
        let hz = self.settings.people_hz;
        let too_soon = hz > 0.0
            && state
                .changed_at
                .is_some_and(|at| now.saturating_duration_since(at).as_secs_f64() * hz < 1.0);
        if too_soon {
            return;
        }
        state.cards.clear();
        state.cards.extend_from_slice(people);
        state.changed_at = Some(now);
        self.recaptured |= std::mem::take(&mut state.captured);
        self.stale = true;
    }

    /// When the lights or the people changed: uploads the lights and draws into `encoder`
    /// every shadow-map layer whose content changed (all of them at the first frame). Each
    /// layer is a depth-only pass with group 0 (the layer) set: `draw.meshes` draws the meshes
    /// (setting group 1 itself), `draw.phantoms` the phantoms (in a virtual light's layers
    /// only), `draw.cards` the layer's cards (its layer index, the cards turned toward its
    /// light; never called without cards). Returns the number of layers drawn.
    pub fn record_if_stale(
        &mut self,
        queue: &wgpu::Queue,
        encoder: &mut wgpu::CommandEncoder,
        draw: Casters<
            impl Fn(&mut wgpu::RenderPass<'_>),
            impl Fn(&mut wgpu::RenderPass<'_>),
            impl Fn(&mut wgpu::RenderPass<'_>, usize, &[Imposter]),
        >,
    ) -> usize {
        if !std::mem::take(&mut self.stale) {
            return 0;
        }
        let (uniform, layers) = self.uniform(&self.lights, &self.people.cards);
        queue.write_buffer(&self.buffer, 0, bytemuck::bytes_of(&uniform));
        let recaptured = std::mem::take(&mut self.recaptured);
        let mut count = 0;
        for (layer, content) in layers.into_iter().enumerate() {
            let Some(last) = self.drawn.get_mut(layer) else {
                break;
            };
            // Unchanged, with no new silhouette on its cards.
            let unchanged = last.as_ref() == Some(&content);
            let new_silhouette = content
                .cards
                .iter()
                .any(|c| recaptured & 1u64.checked_shl(c.layer).unwrap_or(0) != 0);
            if unchanged && !new_silhouette {
                continue;
            }
            queue.write_buffer(
                &self.layer_matrices,
                LAYER_STRIDE * layer as u64,
                bytemuck::bytes_of(&content.matrix),
            );
            let view = &self.layer_views[layer];
            let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("shadow map"),
                color_attachments: &[],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view,
                    depth_ops: Some(wgpu::Operations {
                        load: wgpu::LoadOp::Clear(1.0),
                        store: wgpu::StoreOp::Store,
                    }),
                    stencil_ops: None,
                }),
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            pass.set_pipeline(&self.caster_pipeline);
            pass.set_bind_group(
                0,
                &self.layer_group,
                &[(LAYER_STRIDE * layer as u64) as u32],
            );
            (draw.meshes)(&mut pass);
            if content.phantoms {
                (draw.phantoms)(&mut pass);
            }
            if !content.cards.is_empty() {
                (draw.cards)(&mut pass, layer, &content.cards);
            }
            drop(pass);
            *last = Some(content);
            count += 1;
        }
        count
    }

    /// Forgets what the shadow maps hold (a frame that recorded them failed): the next frame
    /// uploads the lights and draws every map again.
    pub fn forget_drawn(&mut self) {
        self.drawn.iter_mut().for_each(|layer| *layer = None);
        self.stale = true;
    }

    /// The uniform for `lights` with `people` casting shadows in the virtual ones, and what
    /// each shadow-map layer holds.
    fn uniform(
        &self,
        lights: &[DirectLight],
        people: &[Imposter],
    ) -> (LightsUniform, Vec<LayerContent>) {
        let texel = 1.0 / f64::from(self.settings.size);
        let reach = |c: &Imposter| {
            let (min, max) = c.card.reach_bounds();
            Aabb { min, max }
        };
        let mut uniform = LightsUniform {
            counts: [
                lights.len() as f32,
                0.0,
                (MIN_LIGHT_DISTANCE_M * MIN_LIGHT_DISTANCE_M) as f32,
                texel as f32,
            ],
            lights: [LightUniform::default(); MAX_LIGHTS],
            shadow_from_world: [[[0.0; 4]; 4]; MAX_SHADOW_LAYERS],
        };
        let mut matrices: Vec<DMat4> = Vec::new();
        let mut cards: Vec<Vec<Imposter>> = Vec::new();
        let mut phantoms: Vec<bool> = Vec::new();
        for (slot, light) in uniform.lights.iter_mut().zip(lights) {
            // Real people block virtual light only; real light's shadows of them are in the
            // video already.
            let casting = if light.real { &[][..] } else { people };
            let rgb = light.radiance.map(|c| c as f32);
            slot.radiance = [rgb[0], rgb[1], rgb[2], 0.0];
            // No cone: the factor clamps to 1 for every direction.
            slot.spot = [0.0, 0.0, 0.0, -2.0];
            slot.cone = [1.0, 0.0, if light.real { 1.0 } else { 0.0 }, 0.0];
            let (position, radius) = match light.emitter {
                Emitter::Directional { toward } => {
                    let t = DVec3::from(toward).normalize_or(DVec3::Y).as_vec3();
                    slot.vector = [t.x, t.y, t.z, 0.0];
                    slot.shadow = [-1.0, 0.0, 0.0, 1.0];
                    if shadow_layers(light) == 1 {
                        // People between the light and the receivers deepen the map; nobody
                        // beside the receivers can shadow them, so its width stays theirs.
                        let people_boxes: Vec<Aabb> = casting.iter().map(reach).collect();
                        let m = directional_shadow_matrix(toward, &self.bounds, &people_boxes);
                        // One texel in world units: the map spans 2 / |row 0| across.
                        let span = 2.0
                            / m.row(0)
                                .truncate()
                                .length()
                                .max(m.row(1).truncate().length());
                        slot.shadow = [
                            matrices.len() as f32,
                            (NORMAL_OFFSET_TEXELS * span * texel) as f32,
                            0.0,
                            1.0,
                        ];
                        let turned: Vec<Imposter> = casting
                            .iter()
                            .map(|p| Imposter {
                                card: p.card.turned_along(toward),
                                ..*p
                            })
                            .collect();
                        cards.push(in_view(&turned, &m));
                        phantoms.push(!light.real);
                        matrices.push(m);
                    }
                    continue;
                }
                Emitter::Point { position, radius } => (position, radius),
                Emitter::Spot {
                    position,
                    radius,
                    direction,
                    beam_degrees,
                    softness,
                } => {
                    let (outer, inner) = Emitter::cone_cosines(beam_degrees, softness);
                    let d = DVec3::from(direction).normalize_or(DVec3::NEG_Y).as_vec3();
                    slot.spot = [d.x, d.y, d.z, outer as f32];
                    slot.cone[0] = cone_inverse_width(outer, inner) as f32;
                    (position, radius)
                }
            };
            let p = DVec3::from(position);
            slot.vector = [p.x as f32, p.y as f32, p.z as f32, 1.0];
            let inverse_r4 = radius.map_or(0.0, |r| 1.0 / r.max(1e-3).powi(4));
            slot.shadow = [-1.0, 0.0, inverse_r4 as f32, 1.0];
            let faces = shadow_layers(light);
            // A person holding the light (it is inside the space their card can take up) does
            // not shadow it, nor does anyone beyond its radius.
            let casting: Vec<Imposter> = casting
                .iter()
                .filter(|c| {
                    let b = reach(c);
                    let holds = (0..3).all(|i| (b.min[i]..=b.max[i]).contains(&p[i]));
                    !holds && radius.is_none_or(|r| sphere_meets_box(p, r, &b))
                })
                .map(|c| Imposter {
                    card: c.card.turned_toward(position),
                    ..*c
                })
                .collect();
            // Only what the scene needs: no map for a light whose reach holds no caster.
            let in_reach = !casting.is_empty()
                || radius.is_none_or(|r| self.casters.iter().any(|b| sphere_meets_box(p, r, b)));
            if faces == 0 || !in_reach {
                continue;
            }
            let far = radius
                .unwrap_or_else(|| farthest_corner(p, &self.bounds))
                .max(SHADOW_NEAR_M * 4.0);
            let (layers, fov) = match (light.emitter, faces) {
                (
                    Emitter::Spot {
                        direction,
                        beam_degrees,
                        ..
                    },
                    1,
                ) => {
                    let fov = (beam_degrees + 2.0).to_radians();
                    (vec![perspective(p, DVec3::from(direction), fov, far)], fov)
                }
                _ => (cube_faces(p, far), std::f64::consts::FRAC_PI_2),
            };
            slot.shadow[0] = matrices.len() as f32;
            slot.shadow[3] = faces as f32;
            // At distance d a texel spans 2 d tan(fov / 2) / size.
            slot.cone[1] = (NORMAL_OFFSET_TEXELS * 2.0 * (fov / 2.0).tan() * texel) as f32;
            // Each face or map holds the cards in its view only.
            cards.extend(layers.iter().map(|m| in_view(&casting, m)));
            phantoms.extend(layers.iter().map(|_| !light.real));
            matrices.extend(layers);
        }
        for (slot, m) in uniform.shadow_from_world.iter_mut().zip(&matrices) {
            *slot = m.as_mat4().to_cols_array_2d();
        }
        let layers = matrices
            .iter()
            .zip(cards)
            .zip(phantoms)
            .map(|((m, cards), phantoms)| LayerContent {
                matrix: m.as_mat4().to_cols_array_2d(),
                cards,
                phantoms,
            })
            .collect();
        (uniform, layers)
    }
}

/// The cards of `cards` that may land in the clip volume of `m` (a shadow map's matrix): those
/// whose reach box is not wholly outside one of its planes.
fn in_view(cards: &[Imposter], m: &DMat4) -> Vec<Imposter> {
    cards
        .iter()
        .filter(|c| {
            let (min, max) = c.card.reach_bounds();
            let corners = Aabb { min, max }
                .corners()
                .map(|k| *m * DVec3::from(k).extend(1.0));
            // Depth runs 0 to w; x and y -w to w.
            let outside = [
                |v: glam::DVec4| v.x < -v.w,
                |v: glam::DVec4| v.x > v.w,
                |v: glam::DVec4| v.y < -v.w,
                |v: glam::DVec4| v.y > v.w,
                |v: glam::DVec4| v.z < 0.0,
                |v: glam::DVec4| v.z > v.w,
            ];
            !outside.iter().any(|out| corners.iter().all(|v| out(*v)))
        })
        .copied()
        .collect()
}

/// Whether two light lists need the same pipelines and shadow-map layers.
pub(super) fn same_shape(a: &[DirectLight], b: &[DirectLight]) -> bool {
    a.len() == b.len()
        && a.iter()
            .zip(b)
            .all(|(x, y)| shadow_layers(x) == shadow_layers(y))
}

/// Whether the ball of radius `r` around `p` touches the box `b`.
fn sphere_meets_box(p: DVec3, r: f64, b: &Aabb) -> bool {
    let nearest = p.clamp(DVec3::from(b.min), DVec3::from(b.max));
    (nearest - p).length_squared() <= r * r
}

/// The distance from `p` to the farthest corner of `bounds`.
fn farthest_corner(p: DVec3, bounds: &Aabb) -> f64 {
    bounds
        .corners()
        .map(|c| (DVec3::from(c) - p).length())
        .into_iter()
        .fold(0.0, f64::max)
        * 1.05
}

/// A perspective shadow map from `eye` along `forward`, depth 0 at the near plane to 1 at `far`.
fn perspective(eye: DVec3, forward: DVec3, fov: f64, far: f64) -> DMat4 {
    let forward = forward.normalize_or(DVec3::NEG_Y);
    let up = if forward.y.abs() < 0.9 {
        DVec3::Y
    } else {
        DVec3::Z
    };
    DMat4::perspective_rh(fov.min(3.0), 1.0, SHADOW_NEAR_M, far)
        * DMat4::look_to_rh(eye, forward, up)
}

/// The six 90-degree faces of a point light's cube of shadow maps, in the order
/// `lights.wgsl` picks them: +x, -x, +y, -y, +z, -z.
fn cube_faces(eye: DVec3, far: f64) -> Vec<DMat4> {
    [
        DVec3::X,
        DVec3::NEG_X,
        DVec3::Y,
        DVec3::NEG_Y,
        DVec3::Z,
        DVec3::NEG_Z,
    ]
    .into_iter()
    .map(|axis| perspective(eye, axis, std::f64::consts::FRAC_PI_2, far))
    .collect()
}

fn caster_pipeline(
    device: &wgpu::Device,
    layer_layout: &wgpu::BindGroupLayout,
    mesh_layout: &wgpu::BindGroupLayout,
) -> wgpu::RenderPipeline {
    let module = super::shader_module(device, "shadow.wgsl", mrdome_shaders::SHADOW);
    let layout = super::pipeline_layout(device, "shadow map", &[layer_layout, mesh_layout]);
    let attributes = wgpu::vertex_attr_array![0 => Float32x3];
    device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
        label: Some("shadow map"),
        layout: Some(&layout),
        vertex: wgpu::VertexState {
            module: &module,
            entry_point: Some("vs_main"),
            compilation_options: Default::default(),
            buffers: &[Some(wgpu::VertexBufferLayout {
                array_stride: size_of::<mrdome_model::scene::Vertex>() as u64,
                step_mode: wgpu::VertexStepMode::Vertex,
                attributes: &attributes,
            })],
        },
        primitive: wgpu::PrimitiveState {
            topology: wgpu::PrimitiveTopology::TriangleList,
            // Both sides cast: user meshes come with either winding.
            cull_mode: None,
            ..Default::default()
        },
        depth_stencil: Some(caster_depth_state()),
        multisample: Default::default(),
        fragment: None,
        multiview_mask: None,
        cache: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_light_reaches_a_caster_only_when_its_ball_touches_the_box() {
        let b = Aabb {
            min: [0.0, 0.0, 0.0],
            max: [1.0, 1.0, 1.0],
        };
        assert!(
            sphere_meets_box(DVec3::new(0.5, 0.5, 0.5), 0.01, &b),
            "inside"
        );
        assert!(
            sphere_meets_box(DVec3::new(2.0, 0.5, 0.5), 1.0, &b),
            "touching a face"
        );
        assert!(!sphere_meets_box(DVec3::new(2.0, 0.5, 0.5), 0.99, &b));
        let corner = DVec3::new(2.0, 2.0, 2.0);
        assert!(!sphere_meets_box(corner, 1.7, &b) && sphere_meets_box(corner, 1.74, &b));
    }
}
