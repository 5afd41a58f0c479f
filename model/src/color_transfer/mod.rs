//! Reinhard colour transfer in l-alpha-beta: the trusted f64 reference, written to be read.
//!
//! Linear RGB goes to LMS with Reinhard's matrix, is floored at 1e-6, takes log10 and is
//! rotated into l-alpha-beta (DESIGN.md, "Colour transfer"); the inverse matrices are computed
//! here from the forward ones, never copied. Per channel the image being adjusted (the
//! *source*: the render, or in [`ColorTransferMode::VideoToRender`] the camera frame) is moved
//! toward the *reference* statistics (the other image): target mean
//! `mu_s + m (mu_ref - mu_s)`, target variance `var_s + k (var_ref - var_s)`, and
//! `x' = mu_t + (x - mu_s) sqrt(var_t / var_s)`, with scale 1 where `var_s < 1e-12`. The
//! result is converted back, clamped to [0, 1] and blended over the video in linear light.
//!
//! The GPU path (`mrdome_render`'s `color_stats` and `composite.wgsl`) is tested against [`composite`]; the
//! statistics here are two-pass sums in f64, which is exact enough to be the yardstick.
//! [`smoothing`] keeps each user's statistics over time; [`TransferRequest`] and
//! [`TransferReport`] are what a frame asks of the GPU's transfer and what it reports back.

mod request;
pub mod smoothing;
pub mod synthetic;
#[cfg(test)]
mod tests;

use mrdome_protocol::{ColorTransferMode, ColorTransferSettings};
use serde::Serialize;

pub use request::{History, TransferReport, TransferRequest};

use crate::color::{composite_pixel, decode_srgb8, encode_srgb8, keyed_composite_pixel};

/// A 3x3 matrix, row-major: `m[row][column]`.
pub type Mat3 = [[f64; 3]; 3];

/// Reinhard et al. 2001: linear RGB to LMS cone space, rows L, M, S.
pub const LMS_FROM_RGB: Mat3 = [
    [0.3811, 0.5783, 0.0402],
    [0.1967, 0.7244, 0.0782],
    [0.0241, 0.1288, 0.8444],
];
/// LMS values are floored here before the logarithm, so black has a finite l-alpha-beta.
pub const LMS_FLOOR: f64 = 1e-6;
/// Below this source variance a channel is only shifted, never scaled.
pub const MIN_VARIANCE: f64 = 1e-12;
/// Render pixels count toward the render's statistics from this coverage up.
pub const COVERAGE_THRESHOLD: f64 = 0.5;

/// `m * v`.
pub fn mul(m: &Mat3, v: [f64; 3]) -> [f64; 3] {
    std::array::from_fn(|r| m[r][0] * v[0] + m[r][1] * v[1] + m[r][2] * v[2])
}

/// `a * b`.
pub fn mat_mul(a: &Mat3, b: &Mat3) -> Mat3 {
    std::array::from_fn(|r| std::array::from_fn(|c| (0..3).map(|k| a[r][k] * b[k][c]).sum()))
}

/// The inverse of an invertible matrix, by cofactors (exact enough in f64 for these
/// well-conditioned 3x3s; a singular input gives infinities).
pub fn invert(m: &Mat3) -> Mat3 {
    let cofactor = |r: usize, c: usize| {
        let (r0, r1) = ((r + 1) % 3, (r + 2) % 3);
        let (c0, c1) = ((c + 1) % 3, (c + 2) % 3);
        m[r0][c0] * m[r1][c1] - m[r0][c1] * m[r1][c0]
    };
    let det = (0..3).map(|c| m[0][c] * cofactor(0, c)).sum::<f64>();
    // The inverse is the transposed cofactor matrix over the determinant.
    std::array::from_fn(|r| std::array::from_fn(|c| cofactor(c, r) / det))
}

/// log10 LMS to l-alpha-beta: diag(1/sqrt3, 1/sqrt6, 1/sqrt2) [1 1 1; 1 1 -2; 1 -1 0].
pub fn lab_from_log_lms() -> Mat3 {
    let scale = [1.0 / 3f64.sqrt(), 1.0 / 6f64.sqrt(), 1.0 / 2f64.sqrt()];
    let mix: Mat3 = [[1.0, 1.0, 1.0], [1.0, 1.0, -2.0], [1.0, -1.0, 0.0]];
    std::array::from_fn(|r| mix[r].map(|x| x * scale[r]))
}

/// The four matrices of the transfer, the inverses computed from the forward ones.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Matrices {
    pub lms_from_rgb: Mat3,
    pub rgb_from_lms: Mat3,
    pub lab_from_log_lms: Mat3,
    pub log_lms_from_lab: Mat3,
}

impl Default for Matrices {
    fn default() -> Self {
        let lab_from_log_lms = lab_from_log_lms();
        Self {
            lms_from_rgb: LMS_FROM_RGB,
            rgb_from_lms: invert(&LMS_FROM_RGB),
            lab_from_log_lms,
            log_lms_from_lab: invert(&lab_from_log_lms),
        }
    }
}

impl Matrices {
    /// Linear RGB to l-alpha-beta (log10 units).
    pub fn rgb_to_lab(&self, rgb: [f64; 3]) -> [f64; 3] {
        let lms = mul(&self.lms_from_rgb, rgb).map(|c| c.max(LMS_FLOOR).log10());
        mul(&self.lab_from_log_lms, lms)
    }

    /// l-alpha-beta back to linear RGB, unclamped.
    pub fn lab_to_rgb(&self, lab: [f64; 3]) -> [f64; 3] {
        let lms = mul(&self.log_lms_from_lab, lab).map(|c| 10f64.powf(c));
        mul(&self.rgb_from_lms, lms)
    }
}

/// Mean and (population) variance of each l-alpha-beta channel over `count` samples.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct ChannelStats {
    pub count: u64,
    pub mean: [f64; 3],
    pub variance: [f64; 3],
}

impl ChannelStats {
    /// Two-pass statistics: the mean first, then the mean squared deviation from it.
    pub fn of(samples: &[[f64; 3]]) -> Self {
        let weighted: Vec<([f64; 3], u64)> = samples.iter().map(|s| (*s, 1)).collect();
        Self::of_weighted(&weighted)
    }

    /// As [`of`](Self::of) for samples that each stand for `weight` identical pixels.
    pub fn of_weighted(samples: &[([f64; 3], u64)]) -> Self {
        let count: u64 = samples.iter().map(|(_, w)| w).sum();
        if count == 0 {
            return Self::default();
        }
        let n = count as f64;
        let mean: [f64; 3] =
            std::array::from_fn(|c| samples.iter().map(|(s, w)| s[c] * *w as f64).sum::<f64>() / n);
        let variance = std::array::from_fn(|c| {
            samples
                .iter()
                .map(|(s, w)| (s[c] - mean[c]).powi(2) * *w as f64)
                .sum::<f64>()
                / n
        });
        Self {
            count,
            mean,
            variance,
        }
    }
}

/// The per-channel affine map that moves the source image's statistics to the target's.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Transfer {
    /// The source image's mean, subtracted before scaling.
    pub source_mean: [f64; 3],
    pub target_mean: [f64; 3],
    pub target_variance: [f64; 3],
    /// `sqrt(var_t / var_s)`, or 1 where `var_s < MIN_VARIANCE`.
    pub scale: [f64; 3],
}

impl Transfer {
    /// The transfer that moves `source` toward `reference` with variance blend `k` and mean
    /// blend `m`; `None` when either has no samples (there is nothing to match).
    pub fn between(
        source: &ChannelStats,
        reference: &ChannelStats,
        k: f64,
        m: f64,
    ) -> Option<Self> {
        if source.count == 0 || reference.count == 0 {
            return None;
        }
        let target_mean =
            std::array::from_fn(|c| source.mean[c] + m * (reference.mean[c] - source.mean[c]));
        let target_variance: [f64; 3] = std::array::from_fn(|c| {
            source.variance[c] + k * (reference.variance[c] - source.variance[c])
        });
        let scale = std::array::from_fn(|c| {
            if source.variance[c] < MIN_VARIANCE {
                1.0
            } else {
                (target_variance[c] / source.variance[c]).sqrt()
            }
        });
        Some(Self {
            source_mean: source.mean,
            target_mean,
            target_variance,
            scale,
        })
    }

    /// `x' = mu_t + (x - mu_s) * scale`, per channel.
    pub fn apply(&self, lab: [f64; 3]) -> [f64; 3] {
        std::array::from_fn(|c| {
            self.target_mean[c] + (lab[c] - self.source_mean[c]) * self.scale[c]
        })
    }
}

/// One frame's inputs: the camera frame (sRGB RGBA8) and the render (linear RGB, coverage in
/// `[3]`), both `width` x `height`, row 0 at the top.
#[derive(Debug, Clone, Copy)]
pub struct Frame<'a> {
    pub width: u32,
    pub height: u32,
    pub video_srgb: &'a [u8],
    pub render_linear: &'a [[f64; 4]],
    /// `Some(backdrop)`: the video is the chroma key's output (byte 3 of each pixel is its
    /// matte, 255 = real) and the cloth shows the virtual world, the render over this sRGB
    /// backdrop. `None`: an unkeyed frame, the render over the video.
    pub keyed: Option<[u8; 3]>,
}

/// Whether a camera pixel is real (not the key colour) and so belongs to the video's
/// statistics and, in [`ColorTransferMode::VideoToRender`], gets adjusted: matte >= 0.5 in a
/// keyed frame (byte 3 >= 128, as in `color_stats.wgsl`), every pixel of an unkeyed one.
fn is_real_pixel(video_px: &[u8], keyed: Option<[u8; 3]>) -> bool {
    keyed.is_none() || video_px[3] >= 128
}

/// The statistics of the video's real pixels and of the render's covered pixels (coverage
/// >= 0.5), sampling every `stride`-th pixel in x and y from (0, 0).
pub fn statistics(frame: &Frame<'_>, stride: u32) -> (ChannelStats, ChannelStats) {
    let matrices = Matrices::default();
    let stride = stride.max(1) as usize;
    let (w, h) = (frame.width as usize, frame.height as usize);
    let (mut video, mut render) = (Vec::new(), Vec::new());
    for y in (0..h).step_by(stride) {
        for x in (0..w).step_by(stride) {
            let i = y * w + x;
            let px = &frame.video_srgb[i * 4..i * 4 + 4];
            if is_real_pixel(px, frame.keyed) {
                video.push(matrices.rgb_to_lab([0, 1, 2].map(|c| decode_srgb8(px[c]))));
            }
            let r = frame.render_linear[i];
            if r[3] >= COVERAGE_THRESHOLD {
                render.push(matrices.rgb_to_lab([r[0], r[1], r[2]]));
            }
        }
    }
    (ChannelStats::of(&video), ChannelStats::of(&render))
}

/// What [`composite`] computed.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Composited {
    pub video: ChannelStats,
    pub render: ChannelStats,
    /// The transfer applied; `None` when disabled or when either image had no samples.
    pub transfer: Option<Transfer>,
    /// The finished frame, sRGB RGBA8.
    #[serde(skip)]
    pub rgba: Vec<u8>,
}

fn clamp01(x: f64) -> f64 {
    if x.is_nan() { 0.0 } else { x.clamp(0.0, 1.0) }
}

/// The whole frame in f64: statistics, transfer and composite, as DESIGN.md defines them.
/// `reference_override` replaces the reference statistics (the video's, or the render's in
/// video-to-render mode), as temporal smoothing does.
pub fn composite(
    frame: &Frame<'_>,
    settings: &ColorTransferSettings,
    reference_override: Option<&ChannelStats>,
) -> Composited {
    let (video, render) = if settings.enabled {
        statistics(frame, settings.stride)
    } else {
        Default::default()
    };
    let (k, m) = (
        f64::from(settings.variance_blend),
        f64::from(settings.mean_blend),
    );
    let (source, reference) = match settings.mode {
        ColorTransferMode::RenderToVideo => (&render, &video),
        ColorTransferMode::VideoToRender => (&video, &render),
    };
    let reference = match reference_override {
        Some(r) if reference.count > 0 => r,
        _ => reference,
    };
    let transfer = settings
        .enabled
        .then(|| Transfer::between(source, reference, k, m))
        .flatten();
    let rgba = composite_with(frame, settings.mode, transfer.as_ref());
    Composited {
        video,
        render,
        transfer,
        rgba,
    }
}

/// The composite of `frame` with a given transfer (`None`: the plain composite), applied as
/// `mode` says: the pixel half of [`composite`], for comparisons that hold the statistics
/// fixed.
pub fn composite_with(
    frame: &Frame<'_>,
    mode: ColorTransferMode,
    transfer: Option<&Transfer>,
) -> Vec<u8> {
    let matrices = Matrices::default();
    let adjust = |rgb: [f64; 3]| match transfer {
        Some(t) => matrices
            .lab_to_rgb(t.apply(matrices.rgb_to_lab(rgb)))
            .map(clamp01),
        None => rgb.map(clamp01),
    };
    let mut rgba = Vec::with_capacity(frame.video_srgb.len());
    for (v, r) in frame.video_srgb.chunks_exact(4).zip(frame.render_linear) {
        let v: [u8; 4] = [v[0], v[1], v[2], v[3]];
        let linear = [0, 1, 2].map(|c| decode_srgb8(v[c]));
        let rendered = |r: &[f64; 4], adjust_render: bool| {
            let rgb = if r[3] > 0.0 {
                if adjust_render {
                    adjust([r[0], r[1], r[2]])
                } else {
                    [r[0], r[1], r[2]].map(clamp01)
                }
            } else {
                [0.0; 3]
            };
            [rgb[0], rgb[1], rgb[2], r[3]]
        };
        let px = match (mode, frame.keyed) {
            (ColorTransferMode::RenderToVideo, None) => composite_pixel(v, rendered(r, true)),
            (ColorTransferMode::RenderToVideo, Some(backdrop)) => {
                keyed_composite_pixel(v, linear, rendered(r, true), backdrop)
            }
            (ColorTransferMode::VideoToRender, Some(backdrop)) => {
                let video = if transfer.is_some() && is_real_pixel(&v, frame.keyed) {
                    adjust(linear)
                } else {
                    linear
                };
                keyed_composite_pixel(v, video, rendered(r, false), backdrop)
            }
            (ColorTransferMode::VideoToRender, None) if transfer.is_some() => {
                blend_over_linear_video(adjust(linear), v[3], r)
            }
            (ColorTransferMode::VideoToRender, None) => composite_pixel(v, *r),
        };
        rgba.extend_from_slice(&px);
    }
    rgba
}

/// [`composite_pixel`] over a video pixel already in linear light (an adjusted camera pixel).
fn blend_over_linear_video(video: [f64; 3], video_alpha: u8, render: &[f64; 4]) -> [u8; 4] {
    let a = if render[3] > 0.0 {
        render[3].min(1.0)
    } else {
        0.0
    };
    let rgb: [u8; 3] =
        std::array::from_fn(|c| encode_srgb8(a * clamp01(render[c]) + (1.0 - a) * video[c]));
    let alpha = a + (1.0 - a) * f64::from(video_alpha) / 255.0;
    [
        rgb[0],
        rgb[1],
        rgb[2],
        (alpha.clamp(0.0, 1.0) * 255.0 + 0.5).floor() as u8,
    ]
}

/// Smallest magnitudes [`relative_error`] divides by: a mean of alpha or beta near 0 (a grey
/// image) or a variance near 0 (a flat one) is compared absolutely below these. A mean is in
/// log10 units, so 1e-2 is a 2.3 % change in linear light, and 1e-4 of it (the tests'
/// tolerance) about a two-thousandth of an 8-bit level; f32 holds the logarithms of the LMS
/// floor (-6) only to ~1e-6.
pub const MEAN_ERROR_FLOOR: f64 = 1e-2;
pub const VARIANCE_ERROR_FLOOR: f64 = 1e-8;

/// The largest relative difference between two sets of statistics, over the means and the
/// variances of all three channels: `|a - b| / max(|b|, floor)`, with `b` the reference.
pub fn relative_error(a: &ChannelStats, reference: &ChannelStats) -> f64 {
    let rel = |x: f64, r: f64, floor: f64| (x - r).abs() / r.abs().max(floor);
    (0..3)
        .flat_map(|c| {
            [
                rel(a.mean[c], reference.mean[c], MEAN_ERROR_FLOOR),
                rel(a.variance[c], reference.variance[c], VARIANCE_ERROR_FLOOR),
            ]
        })
        .fold(0.0, f64::max)
}
