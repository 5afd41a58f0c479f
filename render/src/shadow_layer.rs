//! One shadow-map layer as both caster draws see it: the meshes' (`lights`) and the people's
//! cards (`imposter_pass`). They share the layer's bind group layout and depth state, so a card
//! draws into a layer exactly as a mesh does.

use std::num::NonZeroU64;

/// The shadow maps' format: the same depth as the mesh pass, compared on lookup.
pub(crate) const SHADOW_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;
/// Offsets into the layer-matrix buffer are multiples of this (the dynamic-offset alignment).
pub(crate) const LAYER_STRIDE: u64 = 256;
/// Bytes bound per layer: a matrix and a vector, the size of the mesh pass's camera uniform,
/// so that the imposter shader, written for a camera, draws into a layer too.
pub(crate) const LAYER_BINDING_BYTES: u64 = 80;

/// Group 0 of the shadow-map draws: one layer's matrix (dynamic offset per layer). The
/// imposter pass builds its caster pipeline on an identical layout.
pub(crate) fn layer_layout(device: &wgpu::Device) -> wgpu::BindGroupLayout {
    device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some("shadow layer"),
        entries: &[wgpu::BindGroupLayoutEntry {
            binding: 0,
            visibility: wgpu::ShaderStages::VERTEX,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Uniform,
                has_dynamic_offset: true,
                min_binding_size: NonZeroU64::new(LAYER_BINDING_BYTES),
            },
            count: None,
        }],
    })
}

/// The depth state of every shadow-map draw (meshes and cards).
pub(crate) fn caster_depth_state() -> wgpu::DepthStencilState {
    wgpu::DepthStencilState {
        format: SHADOW_FORMAT,
        depth_write_enabled: Some(true),
        depth_compare: Some(wgpu::CompareFunction::Less),
        stencil: Default::default(),
        // Slope-scaled: surfaces seen at a grazing angle from the light are pushed back
        // the most, where their depth changes fastest across a texel.
        bias: wgpu::DepthBiasState {
            constant: 0,
            slope_scale: 1.5,
            clamp: 0.0,
        },
    }
}
