//! Deterministic frames for the colour transfer's benchmark and tests: a camera-like video
//! (gradients, stripes, noise) and, for tests, a render of one shaded object, both from a
//! seeded [`SplitMix64`] so that every machine sees the same pixels.

use mrdome_protocol::{Intrinsics, Pose};

use super::SurfaceTriangle;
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

/// A keyed room for the reference region's tests and benchmark: a dome lined with cloth of
/// `key` colour, one real table top (`table`, a phantom of the scene) seen from `pose`, and
/// maybe a person in dark clothes in front. Frames are the chroma key's output: sRGB RGBA8 with
/// the matte in byte 3 (255 real, 0 cloth), exact by construction.
#[derive(Debug, Clone, Copy)]
pub struct KeyedRoom {
    pub width: u32,
    pub height: u32,
    pub pose: Pose,
    pub table: [SurfaceTriangle; 2],
    pub key: [u8; 3],
}

/// A person standing in a [`KeyedRoom`]'s frame: a silhouette centred at `x` (a fraction of the
/// width), grey shirt over black trousers, reaching from `top` to the bottom of the frame.
#[derive(Debug, Clone, Copy)]
pub struct Person {
    pub x: f64,
    pub top: f64,
    pub half_width: f64,
}

impl KeyedRoom {
    /// The bunny-table scene's table from its viewpoint, at `width` x `height`.
    pub fn table_scene(width: u32, height: u32) -> Self {
        let intrinsics = Intrinsics::from_vertical_fov(width, height, 55.0);
        let pose = Pose::look_at([0.0, 1.75, 2.0], [0.0, 0.95, 0.0], intrinsics)
            .expect("the viewpoint looks at its target");
        Self {
            width,
            height,
            pose,
            table: SurfaceTriangle::quad([0.0, 0.75, 0.0], [1.6, 1.0]),
            key: [61, 209, 61],
        }
    }

    /// The frame with the table lit by `light` (linear, per channel; its wood albedo times
    /// this), and `person` in front; with the person's silhouette, per pixel.
    pub fn frame(
        &self,
        light: [f64; 3],
        person: Option<Person>,
        seed: u64,
    ) -> (Vec<u8>, Vec<bool>) {
        let mut rng = SplitMix64::new(seed);
        let (w, h) = (self.width, self.height);
        let origin = self.pose.position.map(f64::from);
        let mut rgba = Vec::with_capacity(w as usize * h as usize * 4);
        let mut people = Vec::with_capacity(w as usize * h as usize);
        for y in 0..h {
            for x in 0..w {
                let (u, v) = (
                    (f64::from(x) + 0.5) / f64::from(w),
                    (f64::from(y) + 0.5) / f64::from(h),
                );
                let grain = 0.9 + 0.2 * f64::from(rng.next_f32());
                let on = person.filter(|p| (u - p.x).abs() <= p.half_width && v >= p.top);
                let linear = if let Some(p) = on {
                    // Shirt above the middle of the figure, trousers below.
                    let shirt = v < p.top + 0.45 * (1.0 - p.top);
                    Some(if shirt {
                        [0.22, 0.22, 0.24]
                    } else {
                        [0.015, 0.015, 0.02]
                    })
                } else {
                    self.pose
                        .pixel_ray([f64::from(x) + 0.5, f64::from(y) + 0.5])
                        .filter(|dir| self.table.iter().any(|t| t.hit(origin, *dir)))
                        .map(|_| [0.55, 0.42, 0.3].map(|a| a * grain))
                        .map(|albedo| std::array::from_fn(|c| albedo[c] * light[c]))
                };
                people.push(on.is_some());
                match linear {
                    Some(rgb) => {
                        let rgb: [f64; 3] = rgb;
                        rgba.extend(rgb.map(|c| crate::color::encode_srgb8(c.clamp(0.0, 1.0))));
                        rgba.push(255);
                    }
                    None => {
                        rgba.extend(self.key);
                        rgba.push(0);
                    }
                }
            }
        }
        (rgba, people)
    }

    /// Bare cloth: no real pixel.
    pub fn cloth(&self) -> Vec<u8> {
        let [r, g, b] = self.key;
        (0..self.width * self.height)
            .flat_map(|_| [r, g, b, 0])
            .collect()
    }

    /// Bare cloth but for `frame`'s first real pixel (a reference region of one pixel).
    pub fn one_real_pixel(&self, frame: &[u8]) -> Vec<u8> {
        let mut out = self.cloth();
        if let Some(i) = frame.chunks_exact(4).position(|p| p[3] == 255) {
            out[i * 4..i * 4 + 4].copy_from_slice(&frame[i * 4..i * 4 + 4]);
        }
        out
    }
}

/// A keyed frame with every real pixel painted `rgb` (black and saturated video), the cloth
/// and the matte as they were.
pub fn paint_real(frame: &[u8], rgb: [u8; 3]) -> Vec<u8> {
    frame
        .chunks_exact(4)
        .flat_map(|p| {
            if p[3] == 0 {
                [p[0], p[1], p[2], 0]
            } else {
                [rgb[0], rgb[1], rgb[2], p[3]]
            }
        })
        .collect()
}
