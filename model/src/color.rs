//! The trusted slow path: the composite pass in f64 on the CPU, pixel by pixel.
//!
//! Tests run the GPU composite and compare each byte with [`composite_pixel`] (within one
//! 8-bit level, and exactly where nothing covers the video). The transfer functions are
//! IEC 61966-2-1's exact piecewise curves; the GPU's decode table is built from
//! [`srgb_to_linear`] so both sides share one definition.

/// sRGB-encoded value in [0, 1] to linear light (IEC 61966-2-1).
pub fn srgb_to_linear(encoded: f64) -> f64 {
    if encoded <= 0.04045 {
        encoded / 12.92
    } else {
        ((encoded + 0.055) / 1.055).powf(2.4)
    }
}

/// Linear light in [0, 1] to sRGB-encoded (IEC 61966-2-1).
pub fn linear_to_srgb(linear: f64) -> f64 {
    if linear <= 0.003_130_8 {
        linear * 12.92
    } else {
        1.055 * linear.powf(1.0 / 2.4) - 0.055
    }
}

/// Linear light to an 8-bit sRGB code: clamped to [0, 1], encoded, rounded to nearest.
pub fn encode_srgb8(linear: f64) -> u8 {
    let clamped = if linear.is_nan() {
        0.0
    } else {
        linear.clamp(0.0, 1.0)
    };
    (linear_to_srgb(clamped) * 255.0 + 0.5).floor() as u8
}

/// An 8-bit sRGB code to linear light.
pub fn decode_srgb8(code: u8) -> f64 {
    srgb_to_linear(f64::from(code) / 255.0)
}

/// One output pixel of the composite pass.
///
/// `video_srgb` is the camera pixel (sRGB RGB, linear alpha); `render_linear` is the render
/// target's straight-alpha linear colour with coverage in `[3]`. The render is clamped to
/// [0, 1] (colour transfer will happen before this clamp), blended in linear light as
/// `a * render + (1 - a) * video`, and encoded to sRGB rounded to nearest; alpha is
/// `a + (1 - a) * video_alpha`. Where the coverage is 0 (or NaN) the video comes back as it was.
pub fn composite_pixel(video_srgb: [u8; 4], render_linear: [f64; 4]) -> [u8; 4] {
    let a = coverage_of(render_linear);
    if a == 0.0 {
        return video_srgb;
    }
    let clamp01 = |x: f64| if x.is_nan() { 0.0 } else { x.clamp(0.0, 1.0) };
    let mut out = [0u8; 4];
    for c in 0..3 {
        let blended = a * clamp01(render_linear[c]) + (1.0 - a) * decode_srgb8(video_srgb[c]);
        out[c] = encode_srgb8(blended);
    }
    let alpha = a + (1.0 - a) * f64::from(video_srgb[3]) / 255.0;
    out[3] = (alpha.clamp(0.0, 1.0) * 255.0 + 0.5).floor() as u8;
    out
}

/// One pixel of a keyed frame's composite, as `composite.wgsl` computes it where no virtual
/// surface is nearer than the real thing: three layers, the real thing in front (weight the matte, byte 3 of `keyed_srgb`),
/// then the render (`render_linear`, already clamped or colour-transferred, coverage in
/// `[3]`), then the backdrop on the cloth:
/// `m * video + (1 - m) * (a * render + (1 - a) * backdrop)`, sRGB-encoded, opaque.
/// `video_linear` is the keyed colour in linear light (moved by the transfer in
/// video-to-render mode). Real pixels with nothing over them come back byte for byte.
pub fn keyed_composite_pixel(
    keyed_srgb: [u8; 4],
    video_linear: [f64; 3],
    render_linear: [f64; 4],
    backdrop_srgb: [u8; 3],
) -> [u8; 4] {
    let a = coverage_of(render_linear);
    let m = f64::from(keyed_srgb[3]) / 255.0;
    let unmoved = (0..3).all(|c| video_linear[c] == decode_srgb8(keyed_srgb[c]));
    if a == 0.0 && keyed_srgb[3] == 255 && unmoved {
        return keyed_srgb;
    }
    let mut out = [0u8, 0, 0, 255];
    for c in 0..3 {
        let world = a * render_linear[c] + (1.0 - a) * decode_srgb8(backdrop_srgb[c]);
        out[c] = encode_srgb8(m * video_linear[c] + (1.0 - m) * world);
    }
    out
}

/// A render pixel's coverage as the composite takes it: clamped to at most 1, and 0 where it is
/// NaN or not positive (NaN leaves the video alone, as the shader's `!(coverage > 0.0)` does).
fn coverage_of(render_linear: [f64; 4]) -> f64 {
    let coverage = render_linear[3];
    if coverage.is_nan() || coverage <= 0.0 {
        0.0
    } else {
        coverage.min(1.0)
    }
}

/// One pixel of a keyed frame's composite where a virtual surface is nearer than the real thing
/// there (an imposter's card or a phantom gives it a depth, and the render's is nearer): the
/// render in front, then the real thing and the cloth's backdrop behind it:
/// `a * render + (1 - a) * (m * video + (1 - m) * backdrop)`, sRGB-encoded, opaque. Where
/// nothing is rendered it is [`keyed_composite_pixel`].
pub fn keyed_composite_pixel_behind(
    keyed_srgb: [u8; 4],
    video_linear: [f64; 3],
    render_linear: [f64; 4],
    backdrop_srgb: [u8; 3],
) -> [u8; 4] {
    let a = coverage_of(render_linear);
    if a == 0.0 {
        return keyed_composite_pixel(keyed_srgb, video_linear, render_linear, backdrop_srgb);
    }
    let m = f64::from(keyed_srgb[3]) / 255.0;
    let mut out = [0u8, 0, 0, 255];
    for c in 0..3 {
        let real = m * video_linear[c] + (1.0 - m) * decode_srgb8(backdrop_srgb[c]);
        out[c] = encode_srgb8(a * render_linear[c] + (1.0 - a) * real);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_virtual_surface_nearer_than_the_real_thing_covers_it_by_its_coverage() {
        let grey = decode_srgb8(100);
        let render = [0.5, 0.25, 0.0, 0.75];
        let backdrop = [10, 20, 30];
        // Real (matte 255): the render covers three quarters of the video.
        let real = keyed_composite_pixel_behind([100, 100, 100, 255], [grey; 3], render, backdrop);
        let want = [0.5, 0.25, 0.0].map(|r| encode_srgb8(0.75 * r + 0.25 * grey));
        assert_eq!(real, [want[0], want[1], want[2], 255]);
        // Where real is in front the same render is hidden.
        assert_eq!(
            keyed_composite_pixel([100, 100, 100, 255], [grey; 3], render, backdrop),
            [100, 100, 100, 255]
        );
        // A soft edge of the matte: the real layer is the video over the backdrop, behind the
        // render.
        let m = 128.0 / 255.0;
        let edge = keyed_composite_pixel_behind([100, 100, 100, 128], [grey; 3], render, backdrop);
        for c in 0..3 {
            let behind = m * grey + (1.0 - m) * decode_srgb8(backdrop[c]);
            assert_eq!(
                edge[c],
                encode_srgb8(0.75 * [0.5, 0.25, 0.0][c] + 0.25 * behind)
            );
        }
        // Nothing rendered: the pixel as if real were in front, byte for byte.
        let bare = [0.5, 0.25, 0.0, 0.0];
        assert_eq!(
            keyed_composite_pixel_behind([100, 100, 100, 255], [grey; 3], bare, backdrop),
            [100, 100, 100, 255]
        );
    }

    #[test]
    fn transfer_functions_invert_each_other_and_meet_at_the_knee() {
        for i in 0..=1000 {
            let x = f64::from(i) / 1000.0;
            assert!((linear_to_srgb(srgb_to_linear(x)) - x).abs() < 1e-12, "{x}");
        }
        // The two pieces agree where they meet (to the standard's 4-digit constants).
        let knee_linear_piece = 0.04045 / 12.92;
        let knee_power_piece = ((0.04045 + 0.055) / 1.055_f64).powf(2.4);
        assert!((knee_linear_piece - knee_power_piece).abs() < 1e-7);
        assert_eq!(encode_srgb8(0.0), 0);
        assert_eq!(encode_srgb8(1.0), 255);
        assert_eq!(encode_srgb8(f64::NAN), 0);
        assert_eq!(encode_srgb8(7.0), 255);
        // Linear 0.5 is code 188 (0.7354 encoded), not 128.
        assert_eq!(encode_srgb8(0.5), 188);
    }

    #[test]
    fn every_code_survives_decode_then_encode() {
        for code in 0..=255u8 {
            assert_eq!(encode_srgb8(decode_srgb8(code)), code);
        }
    }

    #[test]
    fn composite_is_identity_without_coverage_and_render_with_full_coverage() {
        let video = [12, 200, 77, 255];
        assert_eq!(composite_pixel(video, [0.3, 0.1, 0.9, 0.0]), video);
        assert_eq!(composite_pixel(video, [0.3, 0.1, 0.9, f64::NAN]), video);
        let full = composite_pixel(video, [0.5, 0.0, 2.0, 1.0]);
        assert_eq!(full, [188, 0, 255, 255]);
        // Half coverage of black over white is linear 0.5: code 188, not 128.
        assert_eq!(
            composite_pixel([255, 255, 255, 255], [0.0, 0.0, 0.0, 0.5]),
            [188, 188, 188, 255]
        );
        // Alpha is the "over" of coverage and video alpha.
        assert_eq!(composite_pixel([0, 0, 0, 0], [0.0, 0.0, 0.0, 0.5])[3], 128);
    }
}
