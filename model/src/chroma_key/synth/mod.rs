//! Camera frames with exact ground-truth mattes, generated from a seed.
//!
//! A frame is built in linear light: cloth in the key colour under the user's headset light
//! (a radial fall-off from a hot spot and three to five creases: its light ranges from under
//! 50 % to over 130 % of the key colour's at the extremes, the darkest 1 % of the cloth at 50
//! to 75 %, far more than the 30 % the keyer must tolerate), with a slow drift of hue (up to 4
//! degrees) and saturation (up to 6 %) across it; in front, one or two people and often a
//! table, shaped by [`shapes`] and textured with the real person of `greenscreen.jpg`
//! ([`texture`]). Edges are anti-aliased by exact coverage. Spill follows the dome's lighting:
//! the user's headset light falls on everything real in front of the cloth, so real pixels take
//! a cast of the key colour everywhere (3 to 10 % of the cloth's light); the retro-reflective
//! cloth sends its light back toward the headset rather than sideways, so the extra spill at
//! edges is modest (5 to 15 %, fading over 3 pixels). The frame is then sRGB-encoded, given
//! sensor noise (Gaussian, 0.8 to 2.8 levels of 255, more in bright pixels), rounded to 8 bits
//! and passed through the server's own JPEG encoder and decoder ([`JpegCodec`], quality 85,
//! 4:2:0). The truth is the coverage, untouched by any of that.
//!
//! [`ClothLook`] changes the cloth: sharp periodic creases ([`Creases`]: periods of 5 to 25
//! pixels at any angle, troughs at 35 to 60 % of the light between them, a fall-off of up to
//! 45 % toward the frame's far corner, hue drift up to 5 degrees), an exposure, the JPEG
//! quality, a seed of the cloth's own, and [`MotionBlur`]: people moving while the frame is
//! exposed, their edges smeared. [`creased_spec`] draws the creased set from it in two halves
//! that share no seed: [`Split::Tuning`], which settings may be chosen on, and
//! [`Split::HeldOut`], which nothing is tuned on; its sessions show one cloth with people
//! coming and going, at JPEG quality 60 to 90: of every four frames one shows a person in dark
//! clothes ([`Content::DarkPerson`]), one a person in clothes 20 to 40 degrees of hue from the
//! key ([`Content::NearKeyPerson`], [`SynthSpec::near_key`]: the frames the key may lose in
//! part), and every other one people moving.
//!
//! Everything random comes from [`SplitMix64`] streams seeded by [`SynthSpec::seed`]: lighting,
//! shapes and noise each have their own, so a [`Content::BareCloth`] frame of a seed shows the
//! same cloth, lit the same way, as the scene of that seed, as a calibration frame would.

pub mod shapes;
pub mod texture;

use crate::rng::SplitMix64;
use mrdome_protocol::KeyColor;

use self::shapes::{Shape, ShapeKind};
pub use self::texture::Texture;
use crate::codec::{CodecError, JpegCodec};
use crate::color::{decode_srgb8, linear_to_srgb, srgb_to_linear};

/// The key colours of the generated set: the cloth's colour at its median brightness.
pub const KEYS: [(&str, KeyColor); 4] = [
    ("green", KeyColor::new(50, 190, 80)),
    ("blue", KeyColor::new(40, 80, 210)),
    ("magenta", KeyColor::new(200, 50, 180)),
    ("orange", KeyColor::new(235, 125, 30)),
];

/// JPEG quality of generated frames: what a client streaming over Wi-Fi sends.
pub const JPEG_QUALITY: u8 = 85;

/// What stands in front of the cloth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Content {
    /// One or two people and, in half the frames, a table.
    Scene,
    /// Nothing: the bare cloth, as a calibration frame.
    BareCloth,
    /// One person dressed in the key's colour turned by `hue_degrees` around the grey axis, at
    /// 80 % of its saturation: the hard case of clothes close to the key.
    NearKeyPerson { hue_degrees: f64 },
    /// One person dressed in near-black (a seventh of the texture's light): dark, whatever
    /// their hue, and under the headset light's cast of the key.
    DarkPerson,
}

/// Everything that decides a generated frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SynthSpec {
    pub width: u32,
    pub height: u32,
    pub key: KeyColor,
    pub seed: u64,
    pub content: Content,
    /// How the cloth is lit and how the frame is sent.
    pub look: ClothLook,
}

/// The cloth's light and the frame's encoding: [`ClothLook::default`] is the standard set's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClothLook {
    /// Sharp periodic creases in place of the standard set's three to five soft folds.
    pub creases: Option<Creases>,
    /// Scales all the light (on the cloth and on everything in front of it): a lamp dimmed or
    /// a door opened.
    pub exposure: f64,
    /// JPEG quality, 4:2:0.
    pub jpeg_quality: u8,
    /// Seeds the cloth's light instead of [`SynthSpec::seed`]: frames of one cloth with
    /// different people in front of it, as a session sees them.
    pub cloth_seed: Option<u64>,
    /// The people move while the frame is exposed.
    pub motion_blur: Option<MotionBlur>,
}

/// People moving `length` pixels at `angle_degrees` (0: to the right, 90: down) while the frame
/// is exposed: their coverage is its mean over [`MotionBlur::STEPS`] positions along the way,
/// so their edges fade over `length` pixels, and that mean is the truth. (Their colour is
/// taken where they are at mid-exposure: the smear of their texture is left out, that of
/// their outline is what a key meets.) Tables stand still.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionBlur {
    pub length: f64,
    pub angle_degrees: f64,
}

impl MotionBlur {
    /// Positions the coverage is averaged over.
    pub const STEPS: u32 = 8;

    /// The shifts, in pixels, of the positions, centred on mid-exposure.
    fn shifts(&self) -> impl Iterator<Item = [f64; 2]> + '_ {
        let (s, c) = self.angle_degrees.to_radians().sin_cos();
        (0..Self::STEPS).map(move |k| {
            let t = (f64::from(k) + 0.5) / f64::from(Self::STEPS) - 0.5;
            [t * self.length * c, t * self.length * s]
        })
    }
}

impl Default for ClothLook {
    fn default() -> Self {
        Self {
            creases: None,
            exposure: 1.0,
            jpeg_quality: JPEG_QUALITY,
            cloth_seed: None,
            motion_blur: None,
        }
    }
}

/// Creased cloth under a headset light: parallel creases `period` pixels apart (each wavy,
/// as cloth hangs) at `angle_degrees`, their troughs at `trough` of the light between them;
/// the headset light falling off by `falloff` from the frame's hot spot to its farthest
/// corner; the hue drifting by up to `hue_drift_degrees` across the cloth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Creases {
    pub period: f64,
    pub angle_degrees: f64,
    pub trough: f64,
    pub falloff: f64,
    pub hue_drift_degrees: f64,
}

impl Creases {
    /// Creases drawn from `rng` over the whole range the keyer must hold up on: periods of 5
    /// to 25 pixels at any angle, troughs at 35 to 60 %, fall-off of 20 to 45 %, hue drift of
    /// 2 to 5 degrees.
    pub fn draw(rng: &mut SplitMix64) -> Self {
        Self {
            period: rng.range(5.0, 25.0),
            angle_degrees: rng.range(0.0, 180.0),
            trough: rng.range(0.35, 0.6),
            falloff: rng.range(0.2, 0.45),
            hue_drift_degrees: rng.range(2.0, 5.0),
        }
    }
}

impl SynthSpec {
    /// Whether the frame shows clothes near the key's hue ([`Content::NearKeyPerson`]): the
    /// frames a key may lose people in.
    pub fn near_key(&self) -> bool {
        matches!(self.content, Content::NearKeyPerson { .. })
    }
}

/// A generated frame: decoded RGBA8 as a client would send it, and its exact matte.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthFrame {
    pub spec: SynthSpec,
    pub rgba: Vec<u8>,
    /// Coverage of real things per pixel: 1 = real, 0 = cloth.
    pub truth: Vec<f64>,
}

/// A crease: a valley of darkness along a wavy line.
struct Fold {
    /// Unit normal of the line, and the line's distance from the origin along it.
    normal: [f64; 2],
    offset: f64,
    /// The line's sideways wave: amplitude (pixels), frequency (radians per pixel), phase.
    warp: [f64; 3],
    /// Width (pixels) and depth (fraction of the light taken at the bottom) of the valley.
    width: f64,
    depth: f64,
}

/// Light on the cloth: fall-off, creases and drift of hue and saturation.
struct ClothLight {
    hot_spot: [f64; 2],
    falloff: f64,
    radius: f64,
    folds: Vec<Fold>,
    hue_amp: f64,
    sat_amp: f64,
    drift_freq: [f64; 2],
    drift_phase: [f64; 2],
    /// Sharp periodic creases and their fall-off, in place of `folds` and `falloff`.
    creases: Option<Creases>,
    /// Distance from the hot spot to the farthest corner.
    reach: f64,
    /// Divides the raw brightness so that its median over the frame is 1.
    median: f64,
}

impl ClothLight {
    fn new(rng: &mut SplitMix64, w: f64, h: f64, creases: Option<Creases>) -> Self {
        let folds = (0..3 + (rng.next_u64() % 3))
            .map(|_| {
                let angle = rng.range(0.0, std::f64::consts::PI);
                Fold {
                    normal: [angle.cos(), angle.sin()],
                    offset: rng.range(0.1, 0.9) * w.max(h),
                    warp: [
                        rng.range(5.0, 30.0),
                        rng.range(0.005, 0.03),
                        rng.range(0.0, std::f64::consts::TAU),
                    ],
                    width: rng.range(6.0, 30.0),
                    depth: rng.range(0.15, 0.3),
                }
            })
            .collect();
        let mut light = Self {
            hot_spot: [rng.range(0.3, 0.7) * w, rng.range(0.2, 0.6) * h],
            falloff: rng.range(0.2, 0.3),
            radius: 0.6 * w.hypot(h),
            folds,
            hue_amp: rng.range(2.0, 4.0).to_radians(),
            sat_amp: rng.range(0.0, 0.06),
            drift_freq: [rng.range(0.002, 0.008), rng.range(0.002, 0.008)],
            drift_phase: [
                rng.range(0.0, std::f64::consts::TAU),
                rng.range(0.0, std::f64::consts::TAU),
            ],
            creases,
            reach: 1.0,
            median: 1.0,
        };
        if let Some(c) = creases {
            light.hue_amp = c.hue_drift_degrees.to_radians();
        }
        let [hx, hy] = light.hot_spot;
        light.reach = hx.max(w - hx).hypot(hy.max(h - hy));
        // The median over a coarse grid is the median of the frame to well under a percent.
        let mut samples: Vec<f64> = (0..32)
            .flat_map(|j| (0..32).map(move |i| (i, j)))
            .map(|(i, j)| {
                light.raw([
                    (f64::from(i) + 0.5) * w / 32.0,
                    (f64::from(j) + 0.5) * h / 32.0,
                ])
            })
            .collect();
        samples.sort_by(f64::total_cmp);
        light.median = samples[samples.len() / 2];
        light
    }

    fn raw(&self, p: [f64; 2]) -> f64 {
        if let Some(c) = &self.creases {
            return self.creased(c, p);
        }
        let r2 = ((p[0] - self.hot_spot[0]).powi(2) + (p[1] - self.hot_spot[1]).powi(2))
            / (self.radius * self.radius);
        let mut b = 1.0 - self.falloff * r2.min(1.2) + 0.2 * self.falloff;
        for f in &self.folds {
            let [nx, ny] = f.normal;
            let along = -p[0] * ny + p[1] * nx;
            let across = p[0] * nx + p[1] * ny + f.warp[0] * (along * f.warp[1] + f.warp[2]).sin();
            b *= 1.0 - f.depth * (-((across - f.offset) / f.width).powi(2)).exp();
        }
        b
    }

    /// Light of sharp creases: a fall-off quadratic in the distance from the hot spot, and
    /// troughs a fifth of a period wide along lines that wave by a tenth of a period.
    fn creased(&self, c: &Creases, p: [f64; 2]) -> f64 {
        let r = (p[0] - self.hot_spot[0]).hypot(p[1] - self.hot_spot[1]) / self.reach;
        let fall = 1.0 - c.falloff * r * r;
        let (s, cos) = c.angle_degrees.to_radians().sin_cos();
        let along = -p[0] * s + p[1] * cos;
        let wave = 0.1 * c.period * (along * std::f64::consts::TAU / (7.3 * c.period)).sin();
        let phase = ((p[0] * cos + p[1] * s + wave) / c.period).rem_euclid(1.0);
        let from_trough = (phase - 0.5).abs() * c.period;
        let width = 0.2 * c.period;
        fall * (1.0 - (1.0 - c.trough) * (-(from_trough / width).powi(2)).exp())
    }

    /// Linear-light cloth colour at `p` for the linear key colour `key`. The drift of hue and
    /// saturation is applied to the sRGB-encoded colour, where a few degrees look like a few
    /// degrees: turned in linear light, a saturated colour's smallest channel (near zero) would
    /// swing across a large part of its encoded range.
    fn cloth(&self, p: [f64; 2], key: [f64; 3]) -> [f64; 3] {
        let brightness = self.raw(p) / self.median;
        let wave = |k: usize| (p[k] * self.drift_freq[k] + self.drift_phase[k]).sin();
        let hue = self.hue_amp * wave(0);
        let sat = 1.0 - self.sat_amp * (0.5 + 0.5 * wave(1));
        let lit = key.map(|c| (c * brightness).clamp(0.0, 1.0));
        let drifted = rotate_hue(lit.map(linear_to_srgb), hue, sat);
        drifted.map(|e| srgb_to_linear(e.clamp(0.0, 1.0)))
    }
}

/// Turns a colour by `angle` radians around the grey axis and scales its distance from grey by
/// `saturation`.
fn rotate_hue(rgb: [f64; 3], angle: f64, saturation: f64) -> [f64; 3] {
    let grey = (rgb[0] + rgb[1] + rgb[2]) / 3.0;
    let c = rgb.map(|v| v - grey);
    let (s, cos) = angle.sin_cos();
    // Rodrigues' rotation about (1, 1, 1) / sqrt(3); c is perpendicular to that axis.
    let k = 1.0 / 3.0_f64.sqrt();
    let cross = [k * (c[2] - c[1]), k * (c[0] - c[2]), k * (c[1] - c[0])];
    std::array::from_fn(|i| (grey + saturation * (c[i] * cos + cross[i] * s)).max(0.0))
}

/// A foreground shape with its look.
struct Actor {
    shape: Shape,
    /// Texel coordinates = `origin + scale * (p - bounds corner)` (x mirrored when `flip`).
    scale: [f64; 2],
    origin: [f64; 2],
    flip: bool,
    /// Multiplies the texture: a warm white for tables, 1 for people.
    tint: [f64; 3],
    /// Replaces the texture's colour, keeping its brightness variation (near-key clothes).
    solid: Option<[f64; 3]>,
    spill_edge: f64,
    spill_all: f64,
}

impl Actor {
    fn colour(&self, texture: &Texture, p: [f64; 2]) -> [f64; 3] {
        let b = self.shape.bounds;
        let mut u = self.scale[0] * (p[0] - b[0]);
        if self.flip {
            u = self.scale[0] * (b[2] - p[0]);
        }
        let t = texture.sample(
            self.origin[0] + u,
            self.origin[1] + self.scale[1] * (p[1] - b[1]),
        );
        match self.solid {
            Some(colour) => {
                let luma = 0.2126 * t[0] + 0.7152 * t[1] + 0.0722 * t[2];
                colour.map(|c| c * (0.6 + 0.8 * luma.min(0.5)))
            }
            None => std::array::from_fn(|i| t[i] * self.tint[i]),
        }
    }
}

fn actors(spec: &SynthSpec, texture: &Texture, rng: &mut SplitMix64, key: [f64; 3]) -> Vec<Actor> {
    let (w, h) = (f64::from(spec.width), f64::from(spec.height));
    let (tw, th) = texture.size();
    let (tw, th) = (tw as f64, th as f64);
    let person = |rng: &mut SplitMix64, x: f64, solid: Option<[f64; 3]>| {
        let height = h * rng.range(0.55, 0.8);
        let feet = [x, h * rng.range(0.93, 1.02)];
        let shape = shapes::person(rng, feet, height);
        let b = shape.bounds;
        Actor {
            scale: [tw / (b[2] - b[0]).max(1.0), th / (b[3] - b[1]).max(1.0)],
            origin: [0.0, 0.0],
            flip: rng.next_f64() < 0.5,
            tint: [1.0; 3],
            solid,
            spill_edge: rng.range(0.05, 0.15),
            spill_all: rng.range(0.03, 0.1),
            shape,
        }
    };
    match spec.content {
        Content::BareCloth => Vec::new(),
        Content::DarkPerson => {
            let x = w * rng.range(0.4, 0.6);
            let mut dark = person(rng, x, None);
            dark.tint = [1.0 / 7.0; 3];
            vec![dark]
        }
        Content::NearKeyPerson { hue_degrees } => {
            let colour = rotate_hue(key, hue_degrees.to_radians(), 0.8);
            let x = w * rng.range(0.4, 0.6);
            vec![person(rng, x, Some(colour))]
        }
        Content::Scene => {
            let mut out = Vec::new();
            if rng.next_f64() < 0.5 {
                let width = w * rng.range(0.25, 0.4);
                let top = [w * rng.range(0.3, 0.7), h * rng.range(0.55, 0.7)];
                let shape = shapes::table(rng, top, width);
                let scale = rng.range(0.8, 1.5);
                out.push(Actor {
                    scale: [scale, scale],
                    origin: [rng.range(0.0, tw), rng.range(0.0, th)],
                    flip: false,
                    tint: [1.0, 0.96, 0.9],
                    solid: None,
                    spill_edge: rng.range(0.05, 0.15),
                    spill_all: rng.range(0.03, 0.1),
                    shape,
                });
            }
            let people = 1 + (rng.next_u64() % 2) as usize;
            for i in 0..people {
                let slot = (i as f64 + rng.range(0.3, 0.7)) / people as f64;
                out.push(person(rng, w * (0.15 + 0.7 * slot), None));
            }
            out
        }
    }
}

/// Renders one frame.
///
/// # Errors
/// A [`CodecError`] when JPEG encoding or decoding fails.
pub fn generate(
    spec: &SynthSpec,
    texture: &Texture,
    codec: &mut JpegCodec,
) -> Result<SynthFrame, CodecError> {
    let (w, h) = (spec.width, spec.height);
    let key = spec.key.0.map(decode_srgb8);
    let look = &spec.look;
    let light = ClothLight::new(
        &mut SplitMix64::new(look.cloth_seed.unwrap_or(spec.seed)),
        f64::from(w),
        f64::from(h),
        look.creases,
    );
    let mut shape_rng = SplitMix64::new(spec.seed ^ 0x5a5a_0000_0000_0001);
    let actors = actors(spec, texture, &mut shape_rng, key);
    let mut noise = SplitMix64::new(spec.seed ^ 0xa5a5_0000_0000_0002);
    let pixels = w as usize * h as usize;
    let mut rgba = Vec::with_capacity(pixels * 4);
    let mut truth = Vec::with_capacity(pixels);
    for y in 0..h {
        for x in 0..w {
            let p = [f64::from(x) + 0.5, f64::from(y) + 0.5];
            let cloth = light.cloth(p, key);
            let mut colour = cloth;
            let mut uncovered = 1.0;
            // Later actors stand in front of earlier ones.
            for actor in &actors {
                let (coverage, distance) = match look.motion_blur {
                    Some(blur) if actor.shape.kind == ShapeKind::Person => {
                        let mut sum = 0.0;
                        for by in blur.shifts() {
                            sum += actor.shape.coverage_moved(x, y, by).0;
                        }
                        let centre = actor.shape.coverage(x, y).1;
                        (sum / f64::from(MotionBlur::STEPS), centre)
                    }
                    _ => actor.shape.coverage(x, y),
                };
                if coverage <= 0.0 {
                    continue;
                }
                let spill =
                    actor.spill_edge * (-(-distance).max(0.0) / 3.0).exp() + actor.spill_all;
                let f = actor.colour(texture, p);
                for c in 0..3 {
                    let lit = f[c] + spill * cloth[c];
                    colour[c] = coverage * lit + (1.0 - coverage) * colour[c];
                }
                uncovered *= 1.0 - coverage;
            }
            truth.push(1.0 - uncovered);
            for c in colour {
                let e = linear_to_srgb((c * look.exposure).clamp(0.0, 1.0));
                let sigma = (0.8 + 2.0 * e.sqrt()) / 255.0;
                let noisy = (e + sigma * noise.normal()).clamp(0.0, 1.0);
                rgba.push((noisy * 255.0 + 0.5).floor() as u8);
            }
            rgba.push(255);
        }
    }
    let mut jpeg = Vec::new();
    codec.encode_rgba(&rgba, w, h, look.jpeg_quality, &mut jpeg)?;
    codec.decode_rgba(&jpeg, w, h, &mut rgba)?;
    Ok(SynthFrame {
        spec: *spec,
        rgba,
        truth,
    })
}

/// The generated set: `frames_per_key` scenes for each of [`KEYS`], seeds fixed by position.
///
/// # Errors
/// A [`CodecError`] when JPEG encoding or decoding fails.
pub fn standard_set(
    texture: &Texture,
    frames_per_key: usize,
    width: u32,
    height: u32,
) -> Result<Vec<SynthFrame>, CodecError> {
    let mut codec = JpegCodec::new()?;
    let mut frames = Vec::with_capacity(KEYS.len() * frames_per_key);
    for (k, (_, key)) in KEYS.iter().enumerate() {
        for i in 0..frames_per_key {
            let spec = SynthSpec {
                width,
                height,
                key: *key,
                seed: 0x6b65_7900_0000_0000 + (k as u64) * 1000 + i as u64,
                content: Content::Scene,
                look: ClothLook::default(),
            };
            frames.push(generate(&spec, texture, &mut codec)?);
        }
    }
    Ok(frames)
}

/// Which half of the creased set: settings may be chosen on the tuning half; nothing reads the
/// held-out half but the tests and the benchmark that report it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Split {
    Tuning,
    HeldOut,
}

/// Frame `i` of the creased set for key `key_index` of [`KEYS`], `width` x `height`: sharp
/// creases drawn by [`Creases::draw`], JPEG at quality 60 to 90, and in front of the cloth
/// people and tables; of every four frames the second a person in clothes 20 to 40 degrees
/// of hue either side of the key's, the fourth a person in dark clothes; the even frames'
/// people moving 2 to 12 pixels in the exposure, at any angle. The halves draw from seeds
/// that never meet. Frames of one (key, size, `cloth`) share their cloth, as a session's
/// frames do.
pub fn creased_spec(
    split: Split,
    key_index: usize,
    cloth: u64,
    i: u64,
    (width, height): (u32, u32),
) -> SynthSpec {
    let base = match split {
        Split::Tuning => 0x6372_6561_0000_0000,
        Split::HeldOut => 0x686f_6c64_0000_0000,
    };
    let cloth_seed = base + (key_index as u64) * 1_000_000 + cloth * 1000;
    let mut rng = SplitMix64::new(cloth_seed);
    let creases = Creases::draw(&mut rng);
    let mut frame_rng = SplitMix64::new(cloth_seed + i + 1);
    let jpeg_quality = 60 + (frame_rng.next_u64() % 31) as u8;
    let hue = frame_rng.range(20.0, 40.0);
    let side = if frame_rng.next_f64() < 0.5 {
        -1.0
    } else {
        1.0
    };
    let motion_blur = MotionBlur {
        length: frame_rng.range(2.0, 12.0),
        angle_degrees: frame_rng.range(0.0, 360.0),
    };
    SynthSpec {
        width,
        height,
        key: KEYS[key_index % KEYS.len()].1,
        seed: cloth_seed + i + 1,
        content: match i % 4 {
            1 => Content::NearKeyPerson {
                hue_degrees: side * hue,
            },
            3 => Content::DarkPerson,
            _ => Content::Scene,
        },
        look: ClothLook {
            creases: Some(creases),
            exposure: 1.0,
            jpeg_quality,
            cloth_seed: Some(cloth_seed),
            motion_blur: i.is_multiple_of(2).then_some(motion_blur),
        },
    }
}
