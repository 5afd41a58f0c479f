//! Imposters on the GPU: the shared atlas of silhouettes, the capture pass that fills it from
//! keyed camera frames, and the depth-only draw of the cards into a user's view
//! (`shaders/src/silhouette.wgsl`, `shaders/src/imposter.wgsl`).
//!
//! The model and its f64 reference are in [`mrdome_model::imposter`]. Every tracked person has a layer
//! of the atlas (`ATLAS_LAYERS` of [`TEXTURE_WIDTH`] x [`TEXTURE_HEIGHT`] texels, R32Float;
//! layer 0 holds [`body_silhouette`], the stand-in for people nobody sees). In the frame of the
//! camera that sees a person best, `ImposterPass::record_capture` samples that frame's matte
//! over the person's card into their layer, right after the chroma key; every user's frame then
//! draws the cards of everyone else in view (`ImposterPass::record_draw`), alpha-tested
//! against their layer, into that user's *real depth* target, which the composite compares with
//! the mesh pass's depth: a real pixel stays video unless a virtual surface is nearer than the
//! person's card there. All of it is one device and one queue, so a layer written in one user's
//! submission is what the next user's submission reads.
//!
//! The same cards, turned toward a light instead and drawn with a standard-depth variant of
//! the pipeline (`ImposterPass::record_shadow_cards`), make people shadow casters in
//! virtual light (`lights`).

use std::num::NonZeroU64;

use mrdome_protocol::Pose;
use mrdome_protocol::fisheye::{FisheyeModel, RIM_TOLERANCE};

use super::ErrorScopes;
use super::GpuError;
use super::frame::{Imposter, MAX_CARDS, People};
use super::pass::Pass;
use super::plan::{People as PeoplePlan, ViewPlan};
use super::projection::PixelRect;
use super::scene_pass::DEPTH_FORMAT;
use super::wgpu_util::{Target, TextureLayout};
use mrdome_model::imposter::{TEXTURE_HEIGHT, TEXTURE_WIDTH, body_silhouette};
use mrdome_model::lights::MAX_SHADOW_LAYERS;

/// Silhouettes one camera frame captures at most (`MAX_CAPTURES` in `silhouette.wgsl`).
pub const MAX_CAPTURES: usize = 8;
/// Layers of the atlas: layer 0 is the default body, the others are people's.
pub const ATLAS_LAYERS: u32 = 64;
// Sets of layers are the bits of a u64 (`take_captured`).
const _: () = assert!(ATLAS_LAYERS <= 64);
/// The default body's layer.
pub const BODY_LAYER: u32 = 0;

/// `Card` of the shaders that draw or ray-cast cards.
#[derive(Debug, Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
pub(super) struct CardGpu {
    /// Top-left corner; w = layer.
    corner: [f32; 4],
    across: [f32; 4],
    down: [f32; 4],
}

impl CardGpu {
    pub(super) fn new(imposter: &Imposter) -> Self {
        let c = &imposter.card;
        let [tl, tr, _, bl] = c.corners();
        let v = |a: [f64; 3], w: f32| [a[0] as f32, a[1] as f32, a[2] as f32, w];
        let sub = |a: [f64; 3], b: [f64; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
        Self {
            corner: v(tl, imposter.layer as f32),
            across: v(sub(tr, tl), 0.0),
            down: v(sub(bl, tl), 0.0),
        }
    }
}

/// `Cards` of `imposter.wgsl`.
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
struct CardsUniform {
    cards: [CardGpu; MAX_CARDS],
}

/// `LitCard` of `phantom.wgsl`: a card in view and the room's light on it (rgb: pi * ambient
/// plus the environment's irradiance at the card's front; w: its shadow lift, metres).
#[derive(Debug, Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
pub(super) struct LitCardGpu {
    card: CardGpu,
    room: [f32; 4],
}

/// `LitCards` of `phantom.wgsl`.
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
struct LitCardsUniform {
    cards: [LitCardGpu; MAX_CARDS],
}

/// `Params` of `silhouette.wgsl`.
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
struct CaptureParams {
    camera_x: [f32; 4],
    camera_y: [f32; 4],
    camera_z: [f32; 4],
    intrinsics: [f32; 4],
    /// x: 1 for a fisheye lens; y: the largest angle off its axis it images.
    lens: [f32; 4],
    /// k1..k4 of a fisheye lens (0 for an equidistant one).
    k: [f32; 4],
    size: [u32; 2],
    pitch: u32,
    count: u32,
    cards: [CardGpu; MAX_CAPTURES],
}

impl CaptureParams {
    fn new(pose: &Pose, width: u32, height: u32, pitch: u32, captures: &[Imposter]) -> Self {
        let view = super::projection::camera_from_world(pose);
        let row = |i: usize| {
            let r = view.row(i);
            [r.x as f32, r.y as f32, r.z as f32, r.w as f32]
        };
        let k = pose.intrinsics;
        // A lens the pose's validation let through; an invalid one sees nothing.
        let (lens, lens_k) = match pose.fisheye() {
            Ok(None) => ([0.0; 4], [0.0; 4]),
            Ok(Some(camera)) => {
                let rim = camera.max_theta() * (1.0 + RIM_TOLERANCE);
                let k = match camera.model() {
                    FisheyeModel::Equidistant { .. } => [0.0; 4],
                    FisheyeModel::KannalaBrandt { k, .. } => k.map(|k| k as f32),
                };
                ([1.0, rim as f32, 0.0, 0.0], k)
            }
            Err(_) => ([1.0, -1.0, 0.0, 0.0], [0.0; 4]),
        };
        let mut cards = [CardGpu::default(); MAX_CAPTURES];
        for (slot, capture) in cards.iter_mut().zip(captures) {
            *slot = CardGpu::new(capture);
        }
        Self {
            camera_x: row(0),
            camera_y: row(1),
            camera_z: row(2),
            intrinsics: [k.fx, k.fy, k.cx, k.cy],
            lens,
            k: lens_k,
            size: [width, height],
            pitch,
            count: captures.len().min(MAX_CAPTURES) as u32,
            cards,
        }
    }
}

/// The atlas and both pipelines; one per device, shared by every user.
#[derive(Debug)]
pub(super) struct ImposterPass {
    queue: wgpu::Queue,
    /// For copies (tests read layers back); the passes use the views.
    #[cfg_attr(not(test), allow(dead_code))]
    atlas: wgpu::Texture,
    sampled: wgpu::TextureView,
    storage: wgpu::TextureView,
    draw: wgpu::RenderPipeline,
    draw_layout: wgpu::BindGroupLayout,
    lit_layout: wgpu::BindGroupLayout,
    /// The capture through a pinhole and through a fisheye lens (`cs_capture`,
    /// `cs_capture_lens`).
    capture: wgpu::ComputePipeline,
    capture_lens: wgpu::ComputePipeline,
    capture_layout: wgpu::BindGroupLayout,
    /// The cards as shadow casters: the pipeline (standard depth, into a shadow-map layer),
    /// one card list per layer (dynamic offset) and its bind group.
    caster: wgpu::RenderPipeline,
    caster_cards: wgpu::Buffer,
    caster_group: wgpu::BindGroup,
    /// The atlas layers (bit i: layer i) a capture was recorded into since
    /// [`Self::take_captured`].
    captured: u64,
}

/// One user's imposter state for frames of one size.
#[derive(Debug)]
pub(super) struct ImposterTargets {
    /// Depth of the nearest card at each pixel (reversed Z, 0 = none), for the composite.
    pub real_depth: Target,
    cards: wgpu::Buffer,
    draw: wgpu::BindGroup,
    /// The cards the phantom pass lights people on, far to near, with the room's light.
    lit_cards: wgpu::Buffer,
    pub lit: wgpu::BindGroup,
    params: wgpu::Buffer,
    capture: wgpu::BindGroup,
    width: u32,
    height: u32,
    pitch: u32,
}

impl ImposterTargets {
    /// Bytes of GPU memory these targets hold, measured from their texture and buffers.
    pub fn gpu_bytes(&self) -> u64 {
        self.real_depth.gpu_bytes() + self.cards.size() + self.lit_cards.size() + self.params.size()
    }
}

/// The real-depth target and the uniform buffers of a user's [`ImposterTargets`] for frames
/// of one size: what [`ImposterPass::targets`] allocates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct ImposterLayout {
    real_depth: TextureLayout,
    cards: u64,
    lit_cards: u64,
    params: u64,
}

impl ImposterLayout {
    /// The targets of `width` x `height` frames.
    pub fn of(width: u32, height: u32) -> Self {
        Self {
            real_depth: TextureLayout {
                format: DEPTH_FORMAT,
                width,
                height,
            },
            cards: size_of::<CardsUniform>() as u64,
            lit_cards: size_of::<LitCardsUniform>() as u64,
            params: size_of::<CaptureParams>() as u64,
        }
    }

    /// Bytes of all of them.
    pub fn bytes(&self) -> u64 {
        self.real_depth.bytes() + self.cards + self.lit_cards + self.params
    }
}

fn uniform(
    binding: u32,
    visibility: wgpu::ShaderStages,
    size: usize,
) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Uniform,
            has_dynamic_offset: false,
            min_binding_size: NonZeroU64::new(size as u64),
        },
        count: None,
    }
}

/// Bytes of one layer's card list in the casters' buffer (a multiple of the dynamic-offset
/// alignment, 256).
const CARDS_STRIDE: u64 = size_of::<CardsUniform>() as u64;
const _: () = assert!(CARDS_STRIDE.is_multiple_of(256));

/// The draw's layouts: group 1 holds the cards (binding 0, with a dynamic offset for the
/// casters' per-layer lists) and the atlas (binding 1).
fn cards_layout(device: &wgpu::Device, dynamic: bool) -> wgpu::BindGroupLayout {
    let mut cards = uniform(0, wgpu::ShaderStages::VERTEX, size_of::<CardsUniform>());
    if let wgpu::BindingType::Buffer {
        has_dynamic_offset, ..
    } = &mut cards.ty
    {
        *has_dynamic_offset = dynamic;
    }
    device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some("imposter cards"),
        entries: &[cards, atlas_entry(1)],
    })
}

/// The atlas as a card draw's fragment stage reads it.
fn atlas_entry(binding: u32) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::FRAGMENT,
        ty: wgpu::BindingType::Texture {
            sample_type: wgpu::TextureSampleType::Float { filterable: false },
            view_dimension: wgpu::TextureViewDimension::D2Array,
            multisampled: false,
        },
        count: None,
    }
}

/// Group 2 of the phantom pass's people draw (`phantom.wgsl`): the lit cards in view (binding
/// 0) and the atlas (binding 1). Every user's bind group is made with an identical layout,
/// which any rebuilt phantom pass's pipeline accepts (WebGPU compares layouts by entries).
pub(super) fn lit_cards_layout(device: &wgpu::Device) -> wgpu::BindGroupLayout {
    device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some("lit cards"),
        entries: &[
            uniform(
                0,
                wgpu::ShaderStages::VERTEX | wgpu::ShaderStages::FRAGMENT,
                size_of::<LitCardsUniform>(),
            ),
            atlas_entry(1),
        ],
    })
}

/// The card draw into `depth`: the same shader for a camera and for a shadow-map layer
/// (`frame_layout` is either's group 0: 80 bytes, a matrix first).
fn card_pipeline(
    device: &wgpu::Device,
    module: &wgpu::ShaderModule,
    frame_layout: &wgpu::BindGroupLayout,
    cards_layout: &wgpu::BindGroupLayout,
    depth: wgpu::DepthStencilState,
) -> wgpu::RenderPipeline {
    let layout = super::pipeline_layout(device, "imposter", &[frame_layout, cards_layout]);
    device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
        label: Some("imposter"),
        layout: Some(&layout),
        vertex: wgpu::VertexState {
            module,
            entry_point: Some("vs_main"),
            compilation_options: Default::default(),
            buffers: &[],
        },
        primitive: wgpu::PrimitiveState {
            topology: wgpu::PrimitiveTopology::TriangleList,
            // Cards face the viewer, but a shadow pass sees them from anywhere.
            cull_mode: None,
            ..Default::default()
        },
        depth_stencil: Some(depth),
        multisample: Default::default(),
        fragment: Some(wgpu::FragmentState {
            module,
            entry_point: Some("fs_main"),
            compilation_options: Default::default(),
            targets: &[],
        }),
        multiview_mask: None,
        cache: None,
    })
}

impl ImposterPass {
    /// Builds the atlas (the default body in layer 0, every other layer empty) and both
    /// pipelines; `frame_layout` is the mesh pass's camera layout, which the draw shares.
    pub fn new(
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        frame_layout: &wgpu::BindGroupLayout,
    ) -> Self {
        let atlas = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("imposter atlas"),
            size: wgpu::Extent3d {
                width: TEXTURE_WIDTH,
                height: TEXTURE_HEIGHT,
                depth_or_array_layers: ATLAS_LAYERS,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: wgpu::TextureFormat::R32Float,
            usage: wgpu::TextureUsages::TEXTURE_BINDING
                | wgpu::TextureUsages::STORAGE_BINDING
                | wgpu::TextureUsages::COPY_DST
                | wgpu::TextureUsages::COPY_SRC,
            view_formats: &[],
        });
        let body: Vec<f32> = body_silhouette().iter().map(|&v| v as f32).collect();
        queue.write_texture(
            wgpu::TexelCopyTextureInfo {
                texture: &atlas,
                mip_level: 0,
                origin: wgpu::Origin3d {
                    x: 0,
                    y: 0,
                    z: BODY_LAYER,
                },
                aspect: wgpu::TextureAspect::All,
            },
            bytemuck::cast_slice(&body),
            wgpu::TexelCopyBufferLayout {
                offset: 0,
                bytes_per_row: Some(TEXTURE_WIDTH * 4),
                rows_per_image: Some(TEXTURE_HEIGHT),
            },
            wgpu::Extent3d {
                width: TEXTURE_WIDTH,
                height: TEXTURE_HEIGHT,
                depth_or_array_layers: 1,
            },
        );
        let array_view = || {
            atlas.create_view(&wgpu::TextureViewDescriptor {
                dimension: Some(wgpu::TextureViewDimension::D2Array),
                ..Default::default()
            })
        };
        let (sampled, storage) = (array_view(), array_view());

        let draw_layout = cards_layout(device, false);
        let module = super::shader_module(device, "imposter.wgsl", mrdome_shaders::IMPOSTER);
        let draw = card_pipeline(
            device,
            &module,
            frame_layout,
            &draw_layout,
            // Reversed Z, as in the mesh pass: the nearest card wins.
            super::scene_pass::nearest_wins(),
        );
        let caster_layout = cards_layout(device, true);
        // Group 0 is the shadow pass's layer group, which `LightsGpu` binds before the cards
        // are drawn (and rebuilds with its lights): an identical layout made here is
        // compatible with it (WebGPU compares layouts by their entries), so this pipeline
        // outlives any one `LightsGpu`.
        let caster = card_pipeline(
            device,
            &module,
            &super::shadow_layer::layer_layout(device),
            &caster_layout,
            super::shadow_layer::caster_depth_state(),
        );
        let caster_cards = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("imposter shadow casters"),
            size: CARDS_STRIDE * MAX_SHADOW_LAYERS as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let caster_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("imposter shadow casters"),
            layout: &caster_layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                        buffer: &caster_cards,
                        offset: 0,
                        size: NonZeroU64::new(CARDS_STRIDE),
                    }),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: wgpu::BindingResource::TextureView(&sampled),
                },
            ],
        });

        let capture_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("silhouette capture"),
            entries: &[
                uniform(0, wgpu::ShaderStages::COMPUTE, size_of::<CaptureParams>()),
                wgpu::BindGroupLayoutEntry {
                    binding: 1,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Storage { read_only: true },
                        has_dynamic_offset: false,
                        min_binding_size: NonZeroU64::new(4),
                    },
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 2,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::StorageTexture {
                        access: wgpu::StorageTextureAccess::WriteOnly,
                        format: wgpu::TextureFormat::R32Float,
                        view_dimension: wgpu::TextureViewDimension::D2Array,
                    },
                    count: None,
                },
            ],
        });
        let [capture, capture_lens] = super::wgpu_util::compute_pipelines(
            device,
            "silhouette.wgsl",
            mrdome_shaders::SILHOUETTE,
            [
                ("silhouette capture", "cs_capture"),
                ("silhouette capture, fisheye", "cs_capture_lens"),
            ],
            &capture_layout,
            &[],
        );
        Self {
            queue: queue.clone(),
            atlas,
            sampled,
            storage,
            draw,
            draw_layout,
            lit_layout: lit_cards_layout(device),
            capture,
            capture_lens,
            capture_layout,
            caster,
            caster_cards,
            caster_group,
            captured: 0,
        }
    }

    /// The atlas layers a capture was recorded into since the last call (bit i: layer i):
    /// shadow maps holding those people's cards are out of date.
    pub fn take_captured(&mut self) -> u64 {
        std::mem::take(&mut self.captured)
    }

    /// Draws `cards` (turned toward the layer's light) into shadow-map layer `layer`, inside
    /// the layer's pass (`lights`), whose group 0 is set; at most [`MAX_CARDS`].
    pub fn record_shadow_cards(
        &self,
        pass: &mut wgpu::RenderPass<'_>,
        layer: usize,
        cards: &[Imposter],
    ) {
        let cards = &cards[..cards.len().min(MAX_CARDS)];
        if cards.is_empty() || layer >= MAX_SHADOW_LAYERS {
            return;
        }
        let mut uniform = CardsUniform {
            cards: [CardGpu::default(); MAX_CARDS],
        };
        for (slot, imposter) in uniform.cards.iter_mut().zip(cards) {
            *slot = CardGpu::new(imposter);
        }
        let offset = CARDS_STRIDE * layer as u64;
        self.queue
            .write_buffer(&self.caster_cards, offset, bytemuck::bytes_of(&uniform));
        pass.set_pipeline(&self.caster);
        pass.set_bind_group(1, &self.caster_group, &[offset as u32]);
        pass.draw(0..6, 0..cards.len() as u32);
    }

    /// One user's targets: their real-depth target and the bind groups over `keyed` (their
    /// chroma key's output, rows of `pitch` pixels).
    ///
    /// # Errors
    /// [`GpuError::Wgpu`] when allocation fails.
    pub fn targets(
        &self,
        device: &wgpu::Device,
        keyed: &wgpu::Buffer,
        width: u32,
        height: u32,
        pitch: u32,
    ) -> Result<ImposterTargets, GpuError> {
        let scopes = ErrorScopes::push(device);
        let layout = ImposterLayout::of(width, height);
        let real_depth = Target::new(
            device,
            "real depth",
            layout.real_depth,
            // COPY_SRC: tests read the people's depth back.
            wgpu::TextureUsages::RENDER_ATTACHMENT
                | wgpu::TextureUsages::TEXTURE_BINDING
                | wgpu::TextureUsages::COPY_SRC,
        );
        let buffer = |label, size| {
            device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size,
                usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            })
        };
        let cards = buffer("imposter cards", layout.cards);
        let lit_cards = buffer("lit cards", layout.lit_cards);
        let params = buffer("silhouette capture", layout.params);
        let lit = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("lit cards"),
            layout: &self.lit_layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: lit_cards.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: wgpu::BindingResource::TextureView(&self.sampled),
                },
            ],
        });
        let draw = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("imposter cards"),
            layout: &self.draw_layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: cards.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: wgpu::BindingResource::TextureView(&self.sampled),
                },
            ],
        });
        let capture = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("silhouette capture"),
            layout: &self.capture_layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: params.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: keyed.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 2,
                    resource: wgpu::BindingResource::TextureView(&self.storage),
                },
            ],
        });
        scopes.pop().map_err(|source| GpuError::Wgpu {
            context: "allocating imposter targets",
            source,
        })?;
        Ok(ImposterTargets {
            real_depth,
            cards,
            draw,
            lit_cards,
            lit,
            params,
            capture,
            width,
            height,
            pitch,
        })
    }

    /// The atlas, as the draws sample it.
    pub(super) fn atlas(&self) -> &wgpu::TextureView {
        &self.sampled
    }

    /// Whether [`record_draw`](Self::record_draw) draws any of `imposters`.
    pub fn draws(imposters: &[Imposter]) -> bool {
        imposters.iter().any(|c| c.layer < ATLAS_LAYERS)
    }

    /// Records the capture of `captures` (cards turned toward this camera, posed at `pose`)
    /// from the keyed frame `targets` reads; nothing when there are none. Layers past
    /// [`ATLAS_LAYERS`] and captures past [`MAX_CAPTURES`] are left out.
    pub fn record_capture(
        &mut self,
        encoder: &mut wgpu::CommandEncoder,
        targets: &ImposterTargets,
        pose: &Pose,
        captures: &[Imposter],
    ) {
        let captures: Vec<Imposter> = captures
            .iter()
            .filter(|c| c.layer != BODY_LAYER && c.layer < ATLAS_LAYERS)
            .take(MAX_CAPTURES)
            .copied()
            .collect();
        if captures.is_empty() {
            return;
        }
        let layers = captures.iter().fold(0u64, |bits, c| bits | 1u64 << c.layer);
        self.captured |= layers;
        let params = CaptureParams::new(
            pose,
            targets.width,
            targets.height,
            targets.pitch,
            &captures,
        );
        self.queue
            .write_buffer(&targets.params, 0, bytemuck::bytes_of(&params));
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("silhouette capture"),
            timestamp_writes: None,
        });
        pass.set_pipeline(if pose.lens.is_pinhole() {
            &self.capture
        } else {
            &self.capture_lens
        });
        pass.set_bind_group(0, &targets.capture, &[]);
        pass.dispatch_workgroups(
            TEXTURE_WIDTH.div_ceil(8),
            TEXTURE_HEIGHT.div_ceil(8),
            captures.len() as u32,
        );
    }

    /// Writes the cards the phantom pass lights people on into `targets` (those
    /// [`record_draw`](Self::record_draw) draws, far to near from `camera` so that the nearest
    /// person's light is the one left), each with the room's light `room(front)` on the front
    /// it turns toward the camera (pi * ambient plus the environment's E(n)). Returns how many.
    pub fn write_lit_cards(
        &self,
        targets: &ImposterTargets,
        camera: [f64; 3],
        imposters: &[Imposter],
        room: impl Fn([f64; 3]) -> [f64; 3],
    ) -> u32 {
        let mut drawn: Vec<&Imposter> = imposters
            .iter()
            .filter(|c| c.layer < ATLAS_LAYERS)
            .take(MAX_CARDS)
            .collect();
        let distance2 = |c: &Imposter| {
            let b = c.card.bottom_center;
            (0..3).map(|i| (b[i] - camera[i]).powi(2)).sum::<f64>()
        };
        drawn.sort_by(|a, b| distance2(b).total_cmp(&distance2(a)));
        let mut uniform = LitCardsUniform {
            cards: [LitCardGpu::default(); MAX_CARDS],
        };
        for (slot, imposter) in uniform.cards.iter_mut().zip(&drawn) {
            let card = &imposter.card;
            let n = card.normal();
            let c = card.bottom_center;
            let toward: f64 = (0..3).map(|i| n[i] * (camera[i] - c[i])).sum();
            let front = if toward < 0.0 { n.map(|v| -v) } else { n };
            let [r, g, b] = room(front);
            let lift = mrdome_model::imposter::shadow_lift(card);
            *slot = LitCardGpu {
                card: CardGpu::new(imposter),
                room: [r as f32, g as f32, b as f32, lift as f32],
            };
        }
        self.queue
            .write_buffer(&targets.lit_cards, 0, bytemuck::bytes_of(&uniform));
        drawn.len() as u32
    }

    /// Records the depth-only draw of `imposters` into `targets.real_depth` (cleared to 0,
    /// "no card", first), rasterising only inside `scissor`; nothing when
    /// [`draws`](Self::draws) is false.
    /// `frame` is the user's mesh-pass camera bind group.
    pub fn record_draw(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        targets: &ImposterTargets,
        frame: &wgpu::BindGroup,
        imposters: &[Imposter],
        scissor: PixelRect,
    ) {
        let drawn: Vec<&Imposter> = imposters
            .iter()
            .filter(|c| c.layer < ATLAS_LAYERS)
            .take(MAX_CARDS)
            .collect();
        if drawn.is_empty() {
            return;
        }
        let mut uniform = CardsUniform {
            cards: [CardGpu::default(); MAX_CARDS],
        };
        for (slot, imposter) in uniform.cards.iter_mut().zip(&drawn) {
            *slot = CardGpu::new(imposter);
        }
        self.queue
            .write_buffer(&targets.cards, 0, bytemuck::bytes_of(&uniform));
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("imposters"),
            color_attachments: &[],
            depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                view: &targets.real_depth.view,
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
        pass.set_scissor_rect(scissor.x, scissor.y, scissor.width, scissor.height);
        pass.set_pipeline(&self.draw);
        pass.set_bind_group(0, frame, &[]);
        pass.set_bind_group(1, &targets.draw, &[]);
        pass.draw(0..6, 0..drawn.len() as u32);
    }
}

/// One view's imposter targets, the inputs its people come in, and its mesh-pass camera.
#[derive(Debug, Clone, Copy)]
pub(super) struct ImposterView<'v> {
    pub targets: &'v ImposterTargets,
    pub frame: &'v wgpu::BindGroup,
    pub pose: &'v Pose,
    pub people: People<'v>,
}

impl Pass for ImposterPass {
    type View<'v> = ImposterView<'v>;

    /// The silhouettes this camera captures, from the view's matte.
    fn prepare(
        &mut self,
        encoder: &mut wgpu::CommandEncoder,
        plan: &ViewPlan,
        view: ImposterView<'_>,
    ) {
        if plan.people != PeoplePlan::None {
            self.record_capture(encoder, view.targets, view.pose, view.people.captures);
        }
    }

    /// The other people's cards, depth only, inside the meshes' rectangle; over the whole
    /// frame when a colour transfer runs, whose reference region leaves people out wherever
    /// they stand.
    fn record(
        &mut self,
        encoder: &mut wgpu::CommandEncoder,
        plan: &ViewPlan,
        view: ImposterView<'_>,
    ) {
        if let (PeoplePlan::CaptureAndDraw, Some(rect)) = (plan.people, plan.render.drawn()) {
            let scissor = match plan.transfer.statistics() {
                Some(_) => PixelRect::full(plan.size.0, plan.size.1),
                None => rect,
            };
            self.record_draw(
                encoder,
                view.targets,
                view.frame,
                view.people.imposters,
                scissor,
            );
        }
    }
}

#[cfg(test)]
impl ImposterPass {
    /// Reads one layer of the atlas back (row-major, v down), waiting for the GPU.
    pub fn read_layer(&self, device: &wgpu::Device, layer: u32) -> Vec<f32> {
        let row_bytes = TEXTURE_WIDTH * 4;
        let pitch = row_bytes.next_multiple_of(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT);
        let buffer = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("atlas readback"),
            size: u64::from(pitch * TEXTURE_HEIGHT),
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut encoder = device.create_command_encoder(&Default::default());
        encoder.copy_texture_to_buffer(
            wgpu::TexelCopyTextureInfo {
                texture: &self.atlas,
                mip_level: 0,
                origin: wgpu::Origin3d {
                    x: 0,
                    y: 0,
                    z: layer,
                },
                aspect: wgpu::TextureAspect::All,
            },
            wgpu::TexelCopyBufferInfo {
                buffer: &buffer,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(pitch),
                    rows_per_image: Some(TEXTURE_HEIGHT),
                },
            },
            wgpu::Extent3d {
                width: TEXTURE_WIDTH,
                height: TEXTURE_HEIGHT,
                depth_or_array_layers: 1,
            },
        );
        self.queue.submit([encoder.finish()]);
        buffer.slice(..).map_async(wgpu::MapMode::Read, |_| {});
        device
            .poll(wgpu::PollType::wait_indefinitely())
            .expect("poll");
        let view = buffer.slice(..).get_mapped_range().expect("mapped");
        view.chunks_exact(pitch as usize)
            .flat_map(|row| {
                row[..row_bytes as usize]
                    .chunks_exact(4)
                    .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                    .collect::<Vec<_>>()
            })
            .collect()
    }
}
