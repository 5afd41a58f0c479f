//! Camera frames made smaller in linear light, for a server that renders at most so many pixels
//! a frame ([`render_size`]).
//!
//! [`reference_downscale`] is the trusted slow path: each output pixel is the exact average, in
//! linear light, of the source area it covers (an area, or box, filter with fractional weights
//! at the edges), in f64. [`Downscaler`] is the fast path (`fast_image_resize`'s SIMD box
//! convolution over 16-bit linear light, with its sRGB tables); tests hold it to the reference.
//! Averaging the sRGB codes instead would darken every edge between light and dark.
//!
//! Alpha is not light: it is averaged as it is. Camera frames' alpha is ignored by the server
//! anyway (the key makes the matte).

use mrdome_protocol::{Intrinsics, Pose};

use crate::color::{decode_srgb8, encode_srgb8};

/// The size a `width` x `height` frame is drawn at when a frame may have at most `max_pixels`
/// pixels: itself when it fits, else the largest size of (nearly) its aspect within the limit,
/// at least 1x1. The aspect moves by less than a pixel on either axis.
pub fn render_size(width: u32, height: u32, max_pixels: u32) -> (u32, u32) {
    let pixels = u64::from(width) * u64::from(height);
    if pixels <= u64::from(max_pixels) || pixels == 0 {
        return (width, height);
    }
    let scale = (f64::from(max_pixels) / pixels as f64).sqrt();
    let fit = |side: u32| ((f64::from(side) * scale).floor() as u32).clamp(1, side);
    let (mut w, mut h) = (fit(width), fit(height));
    // Rounding can leave the product a little over: take a pixel off the longer side.
    while u64::from(w) * u64::from(h) > u64::from(max_pixels) && (w > 1 || h > 1) {
        if w >= h { w -= 1 } else { h -= 1 }
    }
    (w, h)
}

/// `pose` as seen by the same camera with its image scaled from `from` to `to` pixels: the
/// focal lengths and principal point scale with each axis, so every point projects to the
/// same place in the picture.
pub fn scaled_pose(pose: &Pose, from: (u32, u32), to: (u32, u32)) -> Pose {
    let sx = to.0 as f32 / from.0.max(1) as f32;
    let sy = to.1 as f32 / from.1.max(1) as f32;
    let i = pose.intrinsics;
    Pose {
        intrinsics: Intrinsics {
            fx: i.fx * sx,
            fy: i.fy * sy,
            cx: i.cx * sx,
            cy: i.cy * sy,
        },
        ..*pose
    }
}

/// Why a frame could not be made smaller.
#[derive(Debug, thiserror::Error)]
pub enum DownscaleError {
    #[error("a {width}x{height} RGBA8 frame is {expected} bytes, not {got}")]
    Length {
        width: u32,
        height: u32,
        expected: usize,
        got: usize,
    },
    #[error("cannot downscale {from:?} to {to:?}: the target must be no larger and not empty")]
    Size { from: (u32, u32), to: (u32, u32) },
    #[error("resampling failed: {0}")]
    Resample(String),
}

fn check(src: &[u8], from: (u32, u32), to: (u32, u32)) -> Result<(), DownscaleError> {
    let expected = from.0 as usize * from.1 as usize * 4;
    if src.len() != expected {
        return Err(DownscaleError::Length {
            width: from.0,
            height: from.1,
            expected,
            got: src.len(),
        });
    }
    if to.0 == 0 || to.1 == 0 || to.0 > from.0 || to.1 > from.1 {
        return Err(DownscaleError::Size { from, to });
    }
    Ok(())
}

/// The f64 reference: `src` (packed sRGB RGBA8, `from` pixels) averaged over each output
/// pixel's area into `to` pixels, in linear light; RGB linear, alpha in [0, 1].
///
/// # Errors
/// When `src` is not `from`'s length or `to` is empty or larger than `from`.
pub fn reference_downscale(
    src: &[u8],
    from: (u32, u32),
    to: (u32, u32),
) -> Result<Vec<[f64; 4]>, DownscaleError> {
    check(src, from, to)?;
    // The source pixels output pixel `i` of `n` covers on an axis of `len`, with weights.
    let spans = |len: u32, n: u32| -> Vec<Vec<(usize, f64)>> {
        let step = f64::from(len) / f64::from(n);
        (0..n)
            .map(|i| {
                let (start, end) = (f64::from(i) * step, f64::from(i + 1) * step);
                (0..len as usize)
                    .filter_map(|s| {
                        let covered = end.min(s as f64 + 1.0) - start.max(s as f64);
                        (covered > 0.0).then_some((s, covered / step))
                    })
                    .collect()
            })
            .collect()
    };
    let (xs, ys) = (spans(from.0, to.0), spans(from.1, to.1));
    let mut out = Vec::with_capacity(to.0 as usize * to.1 as usize);
    for row in &ys {
        for column in &xs {
            let mut sum = [0.0; 4];
            for &(y, wy) in row {
                for &(x, wx) in column {
                    let at = (y * from.0 as usize + x) * 4;
                    let w = wx * wy;
                    for c in 0..3 {
                        sum[c] += w * decode_srgb8(src[at + c]);
                    }
                    sum[3] += w * f64::from(src[at + 3]) / 255.0;
                }
            }
            out.push(sum);
        }
    }
    Ok(out)
}

/// [`reference_downscale`]'s result encoded as packed sRGB RGBA8, rounded to nearest.
pub fn encode_reference(linear: &[[f64; 4]]) -> Vec<u8> {
    linear
        .iter()
        .flat_map(|p| {
            [
                encode_srgb8(p[0]),
                encode_srgb8(p[1]),
                encode_srgb8(p[2]),
                (p[3].clamp(0.0, 1.0) * 255.0 + 0.5).floor() as u8,
            ]
        })
        .collect()
}

/// Source pixels one output pixel covers on one axis: the first, and each one's weight
/// (the fraction of the output pixel it covers).
#[derive(Debug, Clone)]
struct Span {
    first: usize,
    weights: Vec<f32>,
}

fn spans(len: u32, n: u32) -> Vec<Span> {
    let step = f64::from(len) / f64::from(n);
    (0..n)
        .map(|i| {
            let (start, end) = (f64::from(i) * step, f64::from(i + 1) * step);
            let first = start.floor() as usize;
            let last = (end.ceil() as usize).min(len as usize);
            let weights = (first..last)
                .map(|s| ((end.min(s as f64 + 1.0) - start.max(s as f64)).max(0.0) / step) as f32)
                .collect();
            Span { first, weights }
        })
        .collect()
}

/// Frames whose result is at least this big are scaled on several threads.
const PARALLEL_BYTES: usize = 1 << 20;
/// The most threads one frame is scaled on.
const MAX_BANDS: usize = 4;

/// Output rows `down` (of `width`-pixel source rows) into `band`: each row's source rows
/// summed down in linear light, then the sum averaged across by `across`, and encoded.
fn downscale_rows(
    src: &[u8],
    width: usize,
    down: &[Span],
    across: &[Span],
    decode: &[f32; 256],
    encode: &[u8],
    band: &mut [u8],
) {
    let last = f32::from(u16::MAX);
    let code = |v: f32| encode[(v.clamp(0.0, 1.0) * last + 0.5) as usize];
    let mut sum = vec![0.0f32; width * 4];
    let mut out = band.chunks_exact_mut(4);
    for span in down {
        sum.fill(0.0);
        for (dy, &wy) in span.weights.iter().enumerate() {
            let source = &src[(span.first + dy) * width * 4..][..width * 4];
            for (sum, p) in sum.chunks_exact_mut(4).zip(source.chunks_exact(4)) {
                sum[0] += wy * decode[usize::from(p[0])];
                sum[1] += wy * decode[usize::from(p[1])];
                sum[2] += wy * decode[usize::from(p[2])];
                sum[3] += wy * f32::from(p[3]);
            }
        }
        for (column, pixel_out) in across.iter().zip(&mut out) {
            let taps = &sum[column.first * 4..][..column.weights.len() * 4];
            let mut pixel = [0.0f32; 4];
            for (tap, &wx) in taps.chunks_exact(4).zip(&column.weights) {
                for c in 0..4 {
                    pixel[c] += wx * tap[c];
                }
            }
            pixel_out.copy_from_slice(&[
                code(pixel[0]),
                code(pixel[1]),
                code(pixel[2]),
                (pixel[3].clamp(0.0, 255.0) + 0.5) as u8,
            ]);
        }
    }
}

/// Every output pixel's span across and down, for one pair of sizes.
#[derive(Debug)]
struct Spans {
    from: (u32, u32),
    to: (u32, u32),
    across: Vec<Span>,
    down: Vec<Span>,
}

/// The fast path: the same area average in f32, separably (the source rows of each output row
/// are summed down, then the sum averaged across), through tables for both transfer curves,
/// over bands of rows on several threads for big frames. It keeps its tables and spans from
/// frame to frame.
pub struct Downscaler {
    /// Each 8-bit sRGB code in linear light.
    decode: [f32; 256],
    /// The 8-bit sRGB code of each 16-bit step of linear light.
    encode: Vec<u8>,
    /// The spans of the last sizes.
    spans: Option<Spans>,
}

impl std::fmt::Debug for Downscaler {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Downscaler").finish_non_exhaustive()
    }
}

impl Default for Downscaler {
    fn default() -> Self {
        Self::new()
    }
}

impl Downscaler {
    pub fn new() -> Self {
        Self {
            decode: std::array::from_fn(|code| decode_srgb8(code as u8) as f32),
            encode: (0..=u16::MAX)
                .map(|step| encode_srgb8(f64::from(step) / f64::from(u16::MAX)))
                .collect(),
            spans: None,
        }
    }

    /// Writes `src` (packed sRGB RGBA8, `from` pixels) averaged into `to` pixels to `out`
    /// (resized to fit), as [`reference_downscale`] and [`encode_reference`] do, to within one
    /// code.
    ///
    /// # Errors
    /// As [`reference_downscale`]; `out` is unchanged after an error.
    pub fn downscale(
        &mut self,
        src: &[u8],
        from: (u32, u32),
        to: (u32, u32),
        out: &mut Vec<u8>,
    ) -> Result<(), DownscaleError> {
        check(src, from, to)?;
        if !matches!(&self.spans, Some(s) if s.from == from && s.to == to) {
            self.spans = Some(Spans {
                from,
                to,
                across: spans(from.0, to.0),
                down: spans(from.1, to.1),
            });
        }
        let Some(Spans { across, down, .. }) = &self.spans else {
            return Err(DownscaleError::Size { from, to });
        };
        let (width, out_width) = (from.0 as usize, to.0 as usize);
        out.clear();
        out.resize(out_width * to.1 as usize * 4, 0);
        // Rows are independent: big frames are split over the cores, in bands of rows.
        let bands = if out.len() >= PARALLEL_BYTES {
            std::thread::available_parallelism()
                .map_or(1, usize::from)
                .min(MAX_BANDS)
        } else {
            1
        };
        let rows_per_band = down.len().div_ceil(bands);
        let (decode, encode) = (&self.decode, &self.encode[..]);
        std::thread::scope(|scope| {
            let mut rest: &mut [u8] = out;
            let mut first = None;
            for rows in down.chunks(rows_per_band) {
                let (band, after) = rest.split_at_mut(rows.len() * out_width * 4);
                rest = after;
                if first.is_none() {
                    first = Some((rows, band));
                } else {
                    scope.spawn(move || {
                        downscale_rows(src, width, rows, across, decode, encode, band)
                    });
                }
            }
            // The first band on this thread, beside the others.
            if let Some((rows, band)) = first {
                downscale_rows(src, width, rows, across, decode, encode, band);
            }
        });
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A frame with smooth gradients, hard light-dark edges and noise: what a camera sees.
    fn frame(width: u32, height: u32) -> Vec<u8> {
        let mut state = 0x9e37_79b9_u32;
        let mut noise = move || {
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            (state % 24) as u8
        };
        (0..height)
            .flat_map(|y| (0..width).map(move |x| (x, y)))
            .flat_map(|(x, y)| {
                let edge = if (x / 3 + y / 5) % 2 == 0 { 230 } else { 10 };
                let ramp = (x * 255 / width.max(1)) as u8;
                [edge, ramp, (y * 255 / height.max(1)) as u8, 255]
            })
            .zip(std::iter::repeat_with(&mut noise))
            .map(|(v, n)| v.saturating_add(n))
            .collect()
    }

    #[test]
    fn render_size_keeps_the_aspect_within_the_limit() {
        assert_eq!(render_size(640, 480, 1920 * 1080), (640, 480));
        assert_eq!(render_size(3840, 2160, 1920 * 1080), (1920, 1080));
        for (w, h, max) in [
            (3840, 2160, 921_600),
            (4096, 1, 100),
            (1, 4096, 7),
            (3001, 1999, 1_000_003),
        ] {
            let (rw, rh) = render_size(w, h, max);
            assert!(
                u64::from(rw) * u64::from(rh) <= u64::from(max),
                "{w}x{h} -> {rw}x{rh}"
            );
            assert!(rw >= 1 && rh >= 1 && rw <= w && rh <= h);
            // Within a pixel of the aspect on each axis.
            let scale = f64::from(rw) / f64::from(w);
            assert!(
                (f64::from(h) * scale - f64::from(rh)).abs() <= 1.0 + f64::from(h) / f64::from(w),
                "{w}x{h} -> {rw}x{rh}"
            );
        }
    }

    #[test]
    fn fast_path_matches_the_f64_area_average() {
        for (from, to) in [
            ((64, 48), (32, 24)),
            ((97, 61), (40, 25)),
            ((384, 216), (192, 108)),
            ((301, 199), (300, 198)),
            ((50, 50), (1, 1)),
        ] {
            let src = frame(from.0, from.1);
            let reference = encode_reference(&reference_downscale(&src, from, to).expect("valid"));
            let mut fast = Vec::new();
            Downscaler::new()
                .downscale(&src, from, to, &mut fast)
                .expect("valid");
            let worst = fast
                .iter()
                .zip(&reference)
                .map(|(a, b)| a.abs_diff(*b))
                .max()
                .unwrap_or(0);
            assert!(worst <= 1, "{from:?} -> {to:?}: off by {worst} codes");
        }
    }

    #[test]
    fn fast_path_matches_the_f64_area_average_on_a_real_camera_frame() {
        // Held out from the generated frames above: the shared green-screen photograph.
        let dir = crate::chroma_key::data::shared_data_for_tests();
        let real = crate::chroma_key::data::greenscreen(&dir).expect("the shared frame");
        let frame = &real.frame;
        let from = (frame.width, frame.height);
        for to in [
            (from.0 / 2, from.1 / 2),
            render_size(from.0, from.1, from.0 * from.1 / 5),
        ] {
            let reference =
                encode_reference(&reference_downscale(&frame.rgba, from, to).expect("valid"));
            let mut fast = Vec::new();
            Downscaler::new()
                .downscale(&frame.rgba, from, to, &mut fast)
                .expect("valid");
            let worst = fast
                .iter()
                .zip(&reference)
                .map(|(a, b)| a.abs_diff(*b))
                .max();
            assert!(
                worst <= Some(1),
                "{from:?} -> {to:?}: off by {worst:?} codes"
            );
        }
    }

    #[test]
    fn averaging_is_in_linear_light() {
        // Black and white columns, halved: linear light's mean (code 188), not the codes' (128).
        let src: Vec<u8> = (0..4 * 2)
            .flat_map(|i| if i % 2 == 0 { [0, 0, 0, 255] } else { [255; 4] })
            .collect();
        let mut out = Vec::new();
        Downscaler::new()
            .downscale(&src, (4, 2), (2, 1), &mut out)
            .expect("valid");
        assert!(
            out.chunks_exact(4).all(|p| p[0].abs_diff(188) <= 1),
            "{out:?}"
        );
    }

    #[test]
    fn a_scaled_pose_projects_points_to_the_same_place_in_the_picture() {
        let pose = Pose::look_at(
            [0.3, 1.6, 2.5],
            [0.0, 1.0, 0.0],
            Intrinsics::from_vertical_fov(3840, 2160, 62.0),
        )
        .expect("pose");
        let (from, to) = ((3840, 2160), (1920, 1080));
        let scaled = scaled_pose(&pose, from, to);
        let (a, b) = (pose.intrinsics, scaled.intrinsics);
        // The same pixel, as a fraction of the picture: (u / width, v / height).
        for (x, y) in [(0.0f32, 0.0f32), (0.5, -0.2), (-0.7, 0.4)] {
            let u = |i: Intrinsics, w: u32, h: u32| {
                ((i.fx * x + i.cx) / w as f32, (i.fy * y + i.cy) / h as f32)
            };
            let (p, q) = (u(a, from.0, from.1), u(b, to.0, to.1));
            assert!(
                (p.0 - q.0).abs() < 1e-6 && (p.1 - q.1).abs() < 1e-6,
                "{p:?} {q:?}"
            );
        }
        assert_eq!(
            (scaled.position, scaled.orientation),
            (pose.position, pose.orientation)
        );
    }

    #[test]
    fn bad_sizes_are_errors() {
        let src = frame(8, 8);
        let mut out = Vec::new();
        let mut d = Downscaler::new();
        assert!(matches!(
            d.downscale(&src[..10], (8, 8), (4, 4), &mut out),
            Err(DownscaleError::Length { .. })
        ));
        assert!(matches!(
            d.downscale(&src, (8, 8), (9, 4), &mut out),
            Err(DownscaleError::Size { .. })
        ));
        assert!(matches!(
            d.downscale(&src, (8, 8), (0, 4), &mut out),
            Err(DownscaleError::Size { .. })
        ));
        assert!(reference_downscale(&src, (8, 8), (4, 0)).is_err());
    }
}
