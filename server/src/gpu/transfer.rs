//! What the renderer's callers say about a frame's colour transfer and what they hear back:
//! [`TransferRequest`] (a user's settings, with the smoothed statistics of earlier frames) in,
//! [`TransferReport`] (the statistics and transfer the GPU used, read back with the frame's
//! pixels) out. The block layout is `color_reduce.wgsl`'s `Transfer`; the request reaches the
//! GPU as its `Params` ([`reduce_params`]).

use mrdome_protocol::ColorTransferMode;

use crate::color_transfer::{ChannelStats, Transfer};

/// What a frame asks of the transfer: the settings, plus the reference statistics of earlier
/// frames and how much this frame's weigh against them (see `color_transfer::smoothing`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TransferRequest {
    pub enabled: bool,
    pub mode: ColorTransferMode,
    pub variance_blend: f32,
    pub mean_blend: f32,
    pub stride: u32,
    pub history: Option<History>,
}

/// Smoothed reference statistics (mean and variance per channel) and this frame's weight.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct History {
    pub mean: [f32; 3],
    pub variance: [f32; 3],
    /// In [0, 1]: 1 ignores the history, 0 keeps it as it was.
    pub weight: f32,
}

impl TransferRequest {
    /// No transfer: the composite blends the render as it is.
    pub const OFF: TransferRequest = TransferRequest {
        enabled: false,
        mode: ColorTransferMode::RenderToVideo,
        variance_blend: 0.0,
        mean_blend: 0.0,
        stride: 1,
        history: None,
    };

    /// The settings' transfer without history.
    pub fn from_settings(s: &mrdome_protocol::ColorTransferSettings) -> Self {
        Self {
            enabled: s.enabled,
            mode: s.mode,
            variance_blend: s.variance_blend,
            mean_blend: s.mean_blend,
            stride: s.stride,
            history: None,
        }
    }
}

/// The statistics and transfer of one frame as the GPU computed them (f32, widened).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct TransferReport {
    pub video: ChannelStats,
    pub render: ChannelStats,
    /// The statistics pulled toward, after smoothing; `count` is this frame's.
    pub reference: ChannelStats,
    pub target_mean: [f64; 3],
    pub target_variance: [f64; 3],
    pub source_mean: [f64; 3],
    pub scale: [f64; 3],
    /// Whether the composite applied the transfer (both images had samples).
    pub applied: bool,
    /// The statistics pass's time on the GPU (both stages), on targets timed with
    /// `Renderer::time_statistics` on a device that has timestamps (else `None`; the
    /// stand-alone statistics are never timed). A rasteriser that draws lazily (lavapipe) may
    /// count in it the end of earlier draws that the pass waits for.
    pub statistics_gpu_ms: Option<f64>,
}

impl TransferReport {
    /// Parses the `Transfer` block of `color_reduce.wgsl` (`color_stats::TRANSFER_BYTES`
    /// long) written for a frame in `mode`.
    pub(super) fn from_bytes(bytes: &[u8], mode: ColorTransferMode) -> Self {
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
        Self {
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

    /// The transfer the composite applied, in the reference's terms (`None` when it did not
    /// apply), to hold the statistics fixed in comparisons.
    pub fn transfer(&self) -> Option<Transfer> {
        self.applied.then_some(Transfer {
            source_mean: self.source_mean,
            target_mean: self.target_mean,
            target_variance: self.target_variance,
            scale: self.scale,
        })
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
