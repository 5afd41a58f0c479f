//! What a frame's colour transfer is asked to do and what it reports back:
//! [`TransferRequest`] (a user's settings, with the smoothed statistics of earlier frames) in,
//! [`TransferReport`] (the statistics and transfer the GPU used, read back with the frame's
//! pixels) out. The renderer (`mrdome-render`'s `transfer`) packs the request as the reduce
//! pass's params and parses the report from its `Transfer` block.

use mrdome_protocol::{ColorTransferMode, ReferenceKind, ReferenceSettings};

use super::{ChannelStats, Transfer};

/// What a frame asks of the transfer: the settings, plus the reference statistics of earlier
/// frames and how much this frame's weigh against them (see `color_transfer::smoothing`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TransferRequest {
    pub enabled: bool,
    pub mode: ColorTransferMode,
    pub variance_blend: f32,
    pub mean_blend: f32,
    pub stride: u32,
    /// Where the reference statistics come from (the scene's).
    pub reference: ReferenceSettings,
    /// Each object matched on its own (render to video).
    pub per_object: bool,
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
        reference: ReferenceSettings::DEFAULT,
        per_object: false,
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
            reference: s.reference,
            per_object: s.per_object,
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
    /// Where they came from (before smoothing), and the samples of the region they came from
    /// (for a fallback, the region that had too few).
    pub reference_kind: Option<ReferenceKind>,
    pub region_samples: u64,
    /// The video's real pixels on phantoms, and the phantoms' area in samples (outside people).
    pub surfaces: ChannelStats,
    pub surface_area: u64,
    /// Each object's statistics (all zero unless the frame was matched object by object),
    /// and whether its own transfer applied.
    pub objects: [ChannelStats; super::MAX_OBJECTS],
    pub object_applied: [bool; super::MAX_OBJECTS],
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
    /// The reference as a frame reports it, in pixels at `stride`.
    pub fn reference_used(&self, stride: u32) -> Option<mrdome_protocol::ReferenceUsed> {
        let s = u64::from(stride.max(1));
        self.reference_kind
            .map(|kind| mrdome_protocol::ReferenceUsed {
                kind,
                pixels: self.region_samples * s * s,
            })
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
