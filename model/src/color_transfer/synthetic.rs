//! Deterministic frames for the colour transfer's benchmark and tests: a camera-like video
//! (gradients, stripes, noise) and, for tests, a render of one shaded object, both from a
//! seeded [`SplitMix64`] so that every machine sees the same pixels.

use crate::rng::SplitMix64;

/// A camera-like sRGB RGBA8 frame: gradients, stripes and noise.
pub fn synthetic_video(w: u32, h: u32, seed: u64) -> Vec<u8> {
    let mut rng = SplitMix64::new(seed);
    let mut rgba = Vec::with_capacity(w as usize * h as usize * 4);
    for y in 0..h {
        for x in 0..w {
            let (u, v) = (x as f32 / w as f32, y as f32 / h as f32);
            let stripe = if (x / 7 + y / 11) % 4 == 0 { 40.0 } else { 0.0 };
            let noise = rng.next_f32() * 24.0;
            let px = [
                30.0 + 160.0 * u + stripe + noise,
                80.0 + 90.0 * v + noise,
                150.0 - 100.0 * u * v + stripe,
            ];
            rgba.extend(px.map(|c| c.clamp(0.0, 255.0) as u8));
            rgba.push(255);
        }
    }
    rgba
}

/// A render: a shaded, tinted ellipse with soft edges over transparent black, values up to
/// about `peak` (past 1 for HDR), covering about a third of the frame.
pub fn synthetic_render(w: u32, h: u32, peak: f32, seed: u64) -> Vec<[f32; 4]> {
    let mut rng = SplitMix64::new(seed);
    let (cx, cy) = (w as f32 * 0.55, h as f32 * 0.45);
    let (rx, ry) = (w as f32 * 0.33, h as f32 * 0.36);
    (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as f32 + 0.5, (i / w) as f32 + 0.5);
            let d = ((x - cx) / rx).powi(2) + ((y - cy) / ry).powi(2);
            let coverage = ((1.0 - d) * 12.0).clamp(0.0, 1.0);
            let shade = (1.2 - d) * peak * (0.8 + 0.2 * rng.next_f32());
            let hue = (x / w as f32) * 0.3;
            [
                shade * (0.85 - hue),
                shade * 0.7,
                shade * (0.5 + hue),
                coverage,
            ]
        })
        .collect()
}
