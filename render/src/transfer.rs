//! The colour transfer on the GPU's side: a [`TransferRequest`] packed as `color_reduce.wgsl`'s
//! `Params` ([`reduce_params`]), and a [`TransferReport`] parsed from its `Transfer` block
//! ([`report_from_bytes`]). The types are `mrdome_model::color_transfer`'s.

use mrdome_model::color_transfer::{ChannelStats, TransferReport, TransferRequest};
use mrdome_protocol::ColorTransferMode;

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
}

/// The reduce pass's params for a frame.
pub(super) fn reduce_params(request: &TransferRequest, partial_count: u32) -> ReduceParams {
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
    }
}
