//! The colour transfer on the GPU's side: a [`TransferRequest`] packed as `color_reduce.wgsl`'s
//! `Params` ([`reduce_params`]), and a [`TransferReport`] parsed from its `Transfer` block
//! ([`report_from_bytes`]). The types are `mrdome_model::color_transfer`'s.

use mrdome_model::color_transfer::{
    ChannelStats, Matrices, TransferReport, TransferRequest, min_samples,
};
use mrdome_protocol::{ColorTransferMode, ReferenceFallback, ReferenceKind, ReferenceRegion};

/// Parses the `Transfer` block of `color_reduce.wgsl` (`color_stats::TRANSFER_BYTES`
/// long) written for a frame in `mode`.
pub(crate) fn report_from_bytes(bytes: &[u8], mode: ColorTransferMode) -> TransferReport {
    let word = |i: usize| {
        let at = i * 4;
        u32::from_le_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]])
    };
    let vec3 = |block: usize| -> [f64; 3] {
        std::array::from_fn(|c| f64::from(f32::from_bits(word(block * 4 + c))))
    };
    let stats = |count: u32, mean: usize| ChannelStats {
        count: u64::from(count),
        mean: vec3(mean),
        variance: vec3(mean + 1),
    };
    let reference_count = match mode {
        ColorTransferMode::RenderToVideo => word(0),
        ColorTransferMode::VideoToRender => word(1),
    };
    TransferReport {
        video: stats(word(0), 1),
        render: stats(word(1), 3),
        reference: stats(reference_count, 5),
        target_mean: vec3(7),
        target_variance: vec3(8),
        source_mean: vec3(9),
        scale: vec3(10),
        applied: word(2) != 0,
        statistics_gpu_ms: None,
        reference_kind: ReferenceKind::from_code(word(60)),
        region_samples: u64::from(word(61)),
        surfaces: stats(word(62), 16),
        surface_area: u64::from(word(63)),
        // Each object's map is 6 vec4s from vec4 18: matrix (3), offset, mean (w: count),
        // variance.
        objects: std::array::from_fn(|o| {
            let block = 18 + 6 * o;
            stats(word((block + 4) * 4 + 3), block + 4)
        }),
        object_applied: std::array::from_fn(|o| {
            f32::from_bits(word((18 + 6 * o + 3) * 4 + 3)) > 0.5
        }),
    }
}

/// `Params` of `color_reduce.wgsl`.
#[derive(Debug, Clone, Copy, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
pub(super) struct ReduceParams {
    partial_count: u32,
    mode: u32,
    variance_blend: f32,
    mean_blend: f32,
    history_weight: f32,
    has_history: u32,
    _pad: [u32; 2],
    history_mean: [f32; 4],
    history_var: [f32; 4],
    surfaces: u32,
    min_samples: u32,
    min_real_fraction: f32,
    fallback: u32,
    fallback_mean: [f32; 4],
    objects: u32,
    _pad2: [u32; 3],
}

/// The reduce pass's params for a frame whose statistics looked for `surface_count` phantoms.
pub(super) fn reduce_params(
    request: &TransferRequest,
    partial_count: u32,
    surface_count: u32,
    objects: bool,
) -> ReduceParams {
    let reference = request.reference;
    let (fallback, mean) = match reference.fallback {
        ReferenceFallback::Render => (0, [0.0; 3]),
        ReferenceFallback::Color(rgb) => (
            1,
            Matrices::default()
                .rgb_to_lab(rgb.map(f64::from))
                .map(|x| x as f32),
        ),
    };
    let fallback_mean = mean;
    let (has_history, weight, mean, var) = match request.history {
        Some(h) => (1, h.weight, h.mean, h.variance),
        None => (0, 1.0, [0.0; 3], [0.0; 3]),
    };
    ReduceParams {
        partial_count,
        mode: match request.mode {
            ColorTransferMode::RenderToVideo => 1,
            ColorTransferMode::VideoToRender => 2,
        },
        variance_blend: request.variance_blend,
        mean_blend: request.mean_blend,
        history_weight: weight,
        has_history,
        _pad: [0; 2],
        history_mean: [mean[0], mean[1], mean[2], 0.0],
        history_var: [var[0], var[1], var[2], 0.0],
        surfaces: u32::from(surface_count > 0 && reference.region == ReferenceRegion::Auto),
        min_samples: u32::try_from(min_samples(reference.min_pixels, request.stride))
            .unwrap_or(u32::MAX),
        min_real_fraction: reference.min_real_fraction,
        fallback,
        fallback_mean: [fallback_mean[0], fallback_mean[1], fallback_mean[2], 0.0],
        objects: u32::from(objects),
        _pad2: [0; 3],
    }
}
