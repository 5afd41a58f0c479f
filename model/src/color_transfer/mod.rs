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
//! The reference statistics stand for the room's light, not for whatever is real in the frame
//! ([`choose_reference`]): pixels on a person's imposter silhouette never count; in a scene
//! with phantoms (real surfaces), the real pixels whose camera ray meets a phantom are the
//! reference, else every real pixel; a region with too few pixels (bare cloth, a phantom out of
//! view or hidden by a passer-by) gives way to the scene's fallback, and the report says which
//! one was used ([`ReferenceKind`]).
//!
//! The GPU path (`mrdome_render`'s `color_stats` and `composite.wgsl`) is tested against [`composite`]; the
//! statistics here are two-pass sums in f64, which is exact enough to be the yardstick.
//! [`smoothing`] keeps each user's statistics over time; [`TransferRequest`] and
//! [`TransferReport`] are what a frame asks of the GPU's transfer and what it reports back.

#[cfg(test)]
mod region_tests;
mod request;
pub mod smoothing;
pub mod synthetic;
#[cfg(test)]
mod tests;

use mrdome_protocol::{
    ColorTransferMode, ColorTransferSettings, Pose, ReferenceFallback, ReferenceKind,
    ReferenceRegion, ReferenceSettings,
};
use serde::Serialize;

pub use request::{History, TransferReport, TransferRequest};

use crate::color::{
    composite_pixel, decode_srgb8, encode_srgb8, keyed_composite_pixel,
    keyed_composite_pixel_behind,
};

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
/// Objects the per-object statistics tell apart: render pixels of object 1..=`MAX_OBJECTS`
/// (the scene's mesh i is object i + 1). Object 0 (the fire, meshes past the last) takes the
/// whole render's transfer.
pub const MAX_OBJECTS: usize = 8;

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
        // The image's own mean is the one the shift is taken from.
        Some(Self::moving(source, source, reference, k, m))
    }

    /// One object's transfer when objects are matched on their own: the object moves by the
    /// light's shift, `m (mu_ref - mu_render)` (an illuminant moves every surface alike in log
    /// LMS, so objects keep their contrast), and its own variance toward the reference's,
    /// `var_o + k (var_ref - var_o)`. `None` when any of the three has no samples.
    pub fn for_object(
        object: &ChannelStats,
        render: &ChannelStats,
        reference: &ChannelStats,
        k: f64,
        m: f64,
    ) -> Option<Self> {
        if object.count == 0 || render.count == 0 || reference.count == 0 {
            return None;
        }
        Some(Self::moving(object, render, reference, k, m))
    }

    /// `source` moved by `m (mu_ref - mu_from)` and its variance toward the reference's.
    fn moving(
        source: &ChannelStats,
        from: &ChannelStats,
        reference: &ChannelStats,
        k: f64,
        m: f64,
    ) -> Self {
        let target_mean =
            std::array::from_fn(|c| source.mean[c] + m * (reference.mean[c] - from.mean[c]));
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
        Self {
            source_mean: source.mean,
            target_mean,
            target_variance,
            scale,
        }
    }

    /// `x' = mu_t + (x - mu_s) * scale`, per channel.
    pub fn apply(&self, lab: [f64; 3]) -> [f64; 3] {
        std::array::from_fn(|c| {
            self.target_mean[c] + (lab[c] - self.source_mean[c]) * self.scale[c]
        })
    }
}

/// One of a phantom's own triangles ([`crate::scene::Phantom::triangles`]), as the reference
/// region sees it: the pixels whose camera ray meets it see the real surface.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfaceTriangle {
    pub corners: [[f64; 3]; 3],
}

impl SurfaceTriangle {
    /// Every phantom's triangles, in the scene's order.
    pub fn of_phantoms(phantoms: &[crate::scene::Phantom]) -> Vec<Self> {
        phantoms
            .iter()
            .flat_map(|p| p.triangles())
            .map(|t| Self {
                corners: t.map(|c| c.to_array()),
            })
            .collect()
    }

    /// The two triangles of a horizontal rectangle centred at `center`, `size` metres along
    /// x and z (a scene's phantom quad, as [`crate::scene::Phantom::triangles`] makes it).
    pub fn quad(center: [f32; 3], size: [f32; 2]) -> [Self; 2] {
        let phantom = crate::scene::Phantom {
            id: String::new(),
            kind: crate::outline::PhantomKind::Table,
            shape: crate::scene::PhantomShape::Quad {
                center,
                size,
                subdivisions: 1,
            },
            albedo: [0.5; 3],
        };
        let [a, b] = [0, 1].map(|i| Self {
            corners: phantom.triangles()[i].map(|c| c.to_array()),
        });
        [a, b]
    }

    /// Whether the ray from `origin` along `dir` meets the triangle in front of the origin
    /// (edges included).
    pub fn hit(&self, origin: [f64; 3], dir: [f64; 3]) -> bool {
        let c = self.corners.map(glam::DVec3::from_array);
        crate::scene::ray_triangle(
            glam::DVec3::from_array(origin),
            glam::DVec3::from_array(dir),
            c,
        )
        .is_some()
    }
}

/// What the reference region needs beyond a frame's pixels.
#[derive(Debug, Clone, Copy)]
pub struct RegionInputs<'a> {
    /// The camera's pose, to find the pixels that see a phantom (`None`: none do).
    pub pose: Option<&'a Pose>,
    /// The scene's phantoms' triangles.
    pub surfaces: &'a [SurfaceTriangle],
    /// Per pixel, whether a person's imposter silhouette covers it (`None`: nobody does).
    pub people: Option<&'a [bool]>,
}

impl RegionInputs<'_> {
    /// No phantoms, nobody: every real pixel is the room.
    pub const NONE: RegionInputs<'static> = RegionInputs {
        pose: None,
        surfaces: &[],
        people: None,
    };

    /// Whether the scene has phantoms the camera can look for.
    pub fn has_surfaces(&self) -> bool {
        self.pose.is_some() && !self.surfaces.is_empty()
    }

    /// Whether pixel `(x, y)`'s camera ray (through its centre) meets a phantom.
    pub fn on_surface(&self, x: u32, y: u32) -> bool {
        let Some(pose) = self.pose else {
            return false;
        };
        let Some(dir) = pose.pixel_ray([f64::from(x) + 0.5, f64::from(y) + 0.5]) else {
            return false;
        };
        let origin = pose.position.map(f64::from);
        self.surfaces.iter().any(|q| q.hit(origin, dir))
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
    /// Phantoms and people, for the reference region.
    pub region: RegionInputs<'a>,
    /// Per render pixel, the object it shows (0: none known), for per-object statistics.
    pub objects: Option<&'a [u8]>,
    /// Per pixel of a keyed frame, whether a virtual surface is nearer than the real thing
    /// there (an imposter's card or a phantom gives it a depth): the render is then in front of
    /// the video (`None`: real things are in front everywhere).
    pub nearer: Option<&'a [bool]>,
}

/// Whether a camera pixel is real (not the key colour) and so belongs to the video's
/// statistics and, in [`ColorTransferMode::VideoToRender`], gets adjusted: matte >= 0.5 in a
/// keyed frame (byte 3 >= 128, as in `color_stats.wgsl`), every pixel of an unkeyed one.
fn is_real_pixel(video_px: &[u8], keyed: Option<[u8; 3]>) -> bool {
    keyed.is_none() || video_px[3] >= 128
}

/// One frame's statistics over its sampling grid.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct FrameStatistics {
    /// The video's real pixels outside people.
    pub video: ChannelStats,
    /// Those of them whose camera ray meets a phantom.
    pub surfaces: ChannelStats,
    /// Samples outside people whose ray meets a phantom, real or not.
    pub surface_area: u64,
    /// The render's covered pixels (coverage >= 0.5).
    pub render: ChannelStats,
    /// Those of each object 1..=[`MAX_OBJECTS`], in order.
    pub objects: [ChannelStats; MAX_OBJECTS],
}

/// The statistics of the video's real pixels (all, and on phantoms) and of the render's covered
/// pixels (coverage >= 0.5), sampling every `stride`-th pixel in x and y from (0, 0).
pub fn statistics(frame: &Frame<'_>, stride: u32) -> FrameStatistics {
    let matrices = Matrices::default();
    let stride = stride.max(1) as usize;
    let (w, h) = (frame.width as usize, frame.height as usize);
    let (mut video, mut surfaces, mut render) = (Vec::new(), Vec::new(), Vec::new());
    let mut objects: [Vec<[f64; 3]>; MAX_OBJECTS] = Default::default();
    let mut surface_area = 0;
    let region = &frame.region;
    for y in (0..h).step_by(stride) {
        for x in (0..w).step_by(stride) {
            let i = y * w + x;
            let px = &frame.video_srgb[i * 4..i * 4 + 4];
            let person = region.people.is_some_and(|p| p[i]);
            let on_surface = !person && region.on_surface(x as u32, y as u32);
            surface_area += u64::from(on_surface);
            if !person && is_real_pixel(px, frame.keyed) {
                let lab = matrices.rgb_to_lab([0, 1, 2].map(|c| decode_srgb8(px[c])));
                video.push(lab);
                if on_surface {
                    surfaces.push(lab);
                }
            }
            let r = frame.render_linear[i];
            if r[3] >= COVERAGE_THRESHOLD {
                let lab = matrices.rgb_to_lab([r[0], r[1], r[2]]);
                render.push(lab);
                let object = frame.objects.map_or(0, |o| usize::from(o[i]));
                if (1..=MAX_OBJECTS).contains(&object) {
                    objects[object - 1].push(lab);
                }
            }
        }
    }
    FrameStatistics {
        video: ChannelStats::of(&video),
        surfaces: ChannelStats::of(&surfaces),
        surface_area,
        render: ChannelStats::of(&render),
        objects: objects.map(|o| ChannelStats::of(&o)),
    }
}

/// The least samples a region must have at `stride` to stand for `min_pixels` pixels.
pub fn min_samples(min_pixels: u32, stride: u32) -> u64 {
    let stride = u64::from(stride.max(1));
    u64::from(min_pixels).div_ceil(stride * stride)
}

/// The statistics a frame's transfer pulls toward, where they came from, and how many of the
/// frame's pixels the region had (samples times stride squared; for a fallback, the pixels
/// of the region that had too few).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Reference {
    pub kind: ReferenceKind,
    pub stats: ChannelStats,
    pub pixels: u64,
}

/// The reference of a frame with these statistics, taken as `settings` say at its stride (with
/// phantoms when `has_surfaces`); `None` when the image being adjusted has no samples.
///
/// Render to video: the phantoms' real pixels where the scene has phantoms, enough of them
/// (`min_pixels`) and enough of the phantoms' area real (`min_real_fraction`); in a scene
/// without phantoms (or region `room`), every real pixel, if enough. Otherwise the fallback: the
/// render's own statistics, or the configured colour as the mean with the render's variance.
/// Video to render: the render's statistics.
pub fn choose_reference(
    stats: &FrameStatistics,
    settings: &ColorTransferSettings,
    has_surfaces: bool,
) -> Option<Reference> {
    let stride = settings.stride.max(1);
    let pixels = |s: &ChannelStats| s.count * u64::from(stride) * u64::from(stride);
    if settings.mode == ColorTransferMode::VideoToRender {
        return (stats.video.count > 0 && stats.render.count > 0).then_some(Reference {
            kind: ReferenceKind::Render,
            stats: stats.render,
            pixels: pixels(&stats.render),
        });
    }
    if stats.render.count == 0 {
        return None;
    }
    let ReferenceSettings {
        region,
        min_pixels,
        min_real_fraction,
        fallback,
    } = settings.reference;
    let enough = min_samples(min_pixels, stride);
    let (candidate, good) = if has_surfaces && region == ReferenceRegion::Auto {
        let s = &stats.surfaces;
        let seen = s.count as f64 >= f64::from(min_real_fraction) * stats.surface_area as f64;
        ((ReferenceKind::Surfaces, s), s.count >= enough && seen)
    } else {
        let s = &stats.video;
        ((ReferenceKind::Room, s), s.count >= enough)
    };
    if good {
        return Some(Reference {
            kind: candidate.0,
            stats: *candidate.1,
            pixels: pixels(candidate.1),
        });
    }
    let stats = match fallback {
        ReferenceFallback::Render => stats.render,
        ReferenceFallback::Color(rgb) => ChannelStats {
            mean: Matrices::default().rgb_to_lab(rgb.map(f64::from)),
            ..stats.render
        },
    };
    Some(Reference {
        kind: ReferenceKind::Fallback,
        stats,
        pixels: pixels(candidate.1),
    })
}

/// What [`composite`] computed.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Composited {
    pub video: ChannelStats,
    pub render: ChannelStats,
    pub surfaces: ChannelStats,
    pub surface_area: u64,
    /// The reference this frame's statistics gave, before any override; `None` when disabled
    /// or when the image being adjusted had no samples.
    pub reference: Option<Reference>,
    /// The transfer applied; `None` when disabled or when either image had no samples.
    pub transfer: Option<Transfer>,
    /// Each object's statistics and, in per-object mode, its transfer.
    pub objects: [ChannelStats; MAX_OBJECTS],
    pub object_transfers: [Option<Transfer>; MAX_OBJECTS],
    /// The finished frame, sRGB RGBA8.
    #[serde(skip)]
    pub rgba: Vec<u8>,
}

fn clamp01(x: f64) -> f64 {
    if x.is_nan() { 0.0 } else { x.clamp(0.0, 1.0) }
}

/// The whole frame in f64: statistics, transfer and composite, as DESIGN.md defines them.
/// `reference_override` replaces the reference statistics ([`choose_reference`]'s), as temporal
/// smoothing does.
pub fn composite(
    frame: &Frame<'_>,
    settings: &ColorTransferSettings,
    reference_override: Option<&ChannelStats>,
) -> Composited {
    // A region of every real pixel looks for no phantoms (nor does the GPU).
    let looked_at = Frame {
        region: RegionInputs {
            surfaces: match settings.reference.region {
                ReferenceRegion::Auto => frame.region.surfaces,
                ReferenceRegion::Room => &[],
            },
            ..frame.region
        },
        ..*frame
    };
    let frame = &looked_at;
    let stats = if settings.enabled {
        statistics(frame, settings.stride)
    } else {
        FrameStatistics::default()
    };
    let (k, m) = (
        f64::from(settings.variance_blend),
        f64::from(settings.mean_blend),
    );
    let source = match settings.mode {
        ColorTransferMode::RenderToVideo => &stats.render,
        ColorTransferMode::VideoToRender => &stats.video,
    };
    let reference = settings
        .enabled
        .then(|| choose_reference(&stats, settings, frame.region.has_surfaces()))
        .flatten();
    // The render's own statistics, unsmoothed, would move nothing: no transfer runs.
    let identity = |r: &Reference| {
        r.kind == ReferenceKind::Fallback
            && settings.reference.fallback == ReferenceFallback::Render
            && reference_override.is_none()
    };
    // The statistics pulled toward, when a transfer runs.
    let pulled = reference
        .filter(|r| !identity(r))
        .map(|r| *reference_override.unwrap_or(&r.stats));
    let transfer = pulled.and_then(|r| Transfer::between(source, &r, k, m));
    let per_object = settings.per_object && settings.mode == ColorTransferMode::RenderToVideo;
    let object_transfers: [Option<Transfer>; MAX_OBJECTS] =
        std::array::from_fn(|o| match (per_object, transfer, pulled) {
            (true, Some(_), Some(r)) => {
                Transfer::for_object(&stats.objects[o], &stats.render, &r, k, m)
            }
            _ => None,
        });
    let rgba = composite_with_objects(frame, settings.mode, transfer.as_ref(), &object_transfers);
    Composited {
        objects: stats.objects,
        object_transfers,
        video: stats.video,
        render: stats.render,
        surfaces: stats.surfaces,
        surface_area: stats.surface_area,
        reference,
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
    composite_with_objects(frame, mode, transfer, &[None; MAX_OBJECTS])
}

/// [`composite_with`], with each object's own transfer where it has one (render pixels of
/// object 1..=[`MAX_OBJECTS`] in `frame.objects`).
pub fn composite_with_objects(
    frame: &Frame<'_>,
    mode: ColorTransferMode,
    transfer: Option<&Transfer>,
    objects: &[Option<Transfer>; MAX_OBJECTS],
) -> Vec<u8> {
    let matrices = Matrices::default();
    let moved = |t: Option<&Transfer>, rgb: [f64; 3]| match t {
        Some(t) => matrices
            .lab_to_rgb(t.apply(matrices.rgb_to_lab(rgb)))
            .map(clamp01),
        None => rgb.map(clamp01),
    };
    let adjust = |rgb: [f64; 3]| moved(transfer, rgb);
    let mut rgba = Vec::with_capacity(frame.video_srgb.len());
    for (i, (v, r)) in frame
        .video_srgb
        .chunks_exact(4)
        .zip(frame.render_linear)
        .enumerate()
    {
        let object = frame.objects.map_or(0, |o| usize::from(o[i]));
        let own = (1..=MAX_OBJECTS)
            .contains(&object)
            .then(|| objects[object - 1].as_ref())
            .flatten();
        let adjust_object = |rgb: [f64; 3]| moved(own.or(transfer), rgb);
        let v: [u8; 4] = [v[0], v[1], v[2], v[3]];
        let linear = [0, 1, 2].map(|c| decode_srgb8(v[c]));
        let keyed = match frame.nearer.is_some_and(|n| n[i]) {
            true => keyed_composite_pixel_behind,
            false => keyed_composite_pixel,
        };
        let rendered = |r: &[f64; 4], adjust_render: bool| {
            let rgb = if r[3] > 0.0 {
                if adjust_render {
                    adjust_object([r[0], r[1], r[2]])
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
                keyed(v, linear, rendered(r, true), backdrop)
            }
            (ColorTransferMode::VideoToRender, Some(backdrop)) => {
                let video = if transfer.is_some() && is_real_pixel(&v, frame.keyed) {
                    adjust(linear)
                } else {
                    linear
                };
                keyed(v, video, rendered(r, false), backdrop)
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
