//! Deterministic frames for the colour transfer's benchmark and tests: a camera-like video
//! (gradients, stripes, noise) and, for tests, a render of one shaded object, both from a
//! seeded SplitMix64 so that every machine sees the same pixels.

/// SplitMix64, so the benchmark's (and the tests') frames are the same on every machine.
#[derive(Debug)]
pub struct Rng(pub u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f32 {
        (self.next() >> 40) as f32 / (1u64 << 24) as f32
    }
}

/// A camera-like sRGB RGBA8 frame: gradients, stripes and noise.
pub fn synthetic_video(w: u32, h: u32, seed: u64) -> Vec<u8> {
    let mut rng = Rng(seed);
    let mut rgba = Vec::with_capacity(w as usize * h as usize * 4);
    for y in 0..h {
        for x in 0..w {
            let (u, v) = (x as f32 / w as f32, y as f32 / h as f32);
            let stripe = if (x / 7 + y / 11) % 4 == 0 { 40.0 } else { 0.0 };
            let noise = rng.unit() * 24.0;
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
    let mut rng = Rng(seed);
    let (cx, cy) = (w as f32 * 0.55, h as f32 * 0.45);
    let (rx, ry) = (w as f32 * 0.33, h as f32 * 0.36);
    (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as f32 + 0.5, (i / w) as f32 + 0.5);
            let d = ((x - cx) / rx).powi(2) + ((y - cy) / ry).powi(2);
            let coverage = ((1.0 - d) * 12.0).clamp(0.0, 1.0);
            let shade = (1.2 - d) * peak * (0.8 + 0.2 * rng.unit());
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
