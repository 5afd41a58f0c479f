//! The trusted slow path: the soft matte, spill suppression and speck clean-up in f64, pixel by
//! pixel, written to be read. The GPU pass (`mrdome_render::key_pass`, `shaders/src/key.wgsl`) computes
//! the same formulas in f32 and is tested against these functions.
//!
//! **Chroma plane.** A pixel's sRGB-encoded values e = (R, G, B) in [0, 1] (not linearised)
//! project onto the hexagonal chroma plane of HSV: `c = (R - (G + B) / 2, sqrt(3) / 2 (G - B))`,
//! whose length is max - min at the six primary and secondary hues. Dividing by brightness
//! makes it a *normalised chroma* `q = c / (max(R, G, B) + 0.055)`. The 0.055 is the sRGB
//! curve's offset: above the curve's linear toe (e > 0.04045), `e + 0.055 = 1.055 L^(1/2.4)`,
//! so scaling the linear light L of all three channels by k scales `e + 0.055` by
//! k^(1/2.4), leaves the differences in `c` scaled by the same factor, and leaves `q` exactly
//! unchanged: a crease that halves the light on the cloth does not move its chroma. Encoded
//! values rather than linear ones because camera and JPEG noise is roughly uniform in encoded
//! values; linearising would amplify it in the shadows of creases by up to 2.4 times.
//!
//! **Matte.** With `d = |q - q_key|`, the chroma matte is `m = clamp((d - similarity) /
//! softness, 0, 1)`. Two guards then pull pixels whose chroma says nothing toward real:
//!
//! - *dark*: a pixel's exposure relative to the key, `x = ((max(e) + 0.055) / (max(e_key) +
//!   0.055))^2.4` (the ratio of their linear light, by the same property of the sRGB curve), is
//!   compared with `dark`, the darkest the cloth gets: `t_dark = clamp((x - 0.7 dark) / (0.3
//!   dark), 0, 1)`. In the dark, chroma is noise divided by a small number; and a pixel darker
//!   than any cloth is something dark standing in front of it (hair, black clothes, the rim
//!   of a dark object mixed with the cloth, whose chroma is still the key's): real, and a
//!   false "real" is the safer mistake. Relative to the key because the user's own light sets
//!   the cloth's brightness, not an absolute level. Where the cloth's light across the frame
//!   is known ([`ClothLevels`], learned by [`online`](super::online)), the exposure is taken
//!   relative to the cloth's local light `l(x, y)` instead, `x / l`: the headset light's
//!   fall-off toward the frame's edge then no longer reads as darkness, and `dark` can be the
//!   depth of the creases alone;
//! - *bright*: `t_bright = clamp((bright - min(e)) / GUARD_RAMP, 0, 1)`: near-white pixels are
//!   highlights and clipped sensor values, whose chroma is the light's, not the surface's; the
//!   key has chroma by construction, so near-white is not the key.
//!
//! Then `alpha = 1 - t_dark t_bright (1 - m)`.
//!
//! **Spill.** Key-coloured light reflected onto real things shifts their hue toward the key.
//! With `h` the unit vector of the key's hue and `p` its perpendicular, the spill of a pixel is
//! `s = max(0, c.h - |c.p| / sqrt(3))`, the amount by which it leans toward the key beyond the
//! hues 60 degrees either side (for a pure green key this is exactly the classic
//! `G - max(R, B)`). Suppression removes `despill * s` along `h`, as the RGB vector with that
//! chroma and zero sum, `D(a, b) = (2a/3, -a/3 + b/sqrt(3), -a/3 - b/sqrt(3))`, so brightness
//! (R + G + B) is kept: `e' = clamp(e - despill s D(h), 0, 1)`. Hues more than 60 degrees from
//! the key (skin under a green key, say) are untouched.
//!
//! **Specks.** On the thresholded matte (real where alpha >= 0.5) a pixel with at most one of
//! its in-frame 8-neighbours on its own side is a speck and flips: a real speck to alpha 0, a
//! key hole to 1. Edges (3 to 5 agreeing neighbours) and lines one pixel wide (2) are left
//! alone, but for a line's tips; frames under 2x2 are never changed.

use super::params::{KeyError, Keyer};

/// Width of the bright guard's ramp, in encoded sRGB.
pub const GUARD_RAMP: f64 = 0.05;

/// Pixels with less than this fraction of `KeyParams::dark` (itself a fraction of the key's
/// light) are real; from there to `dark` the chroma is trusted more and more.
pub const DARK_REAL_FRACTION: f64 = 0.7;

/// The sRGB curve's offset (see the module documentation).
pub const SRGB_OFFSET: f64 = 0.055;

const HALF_SQRT_3: f64 = 0.866_025_403_784_438_6;
const INV_SQRT_3: f64 = 0.577_350_269_189_625_8;

/// The hexagonal chroma of encoded sRGB values: `(R - (G + B) / 2, sqrt(3) / 2 (G - B))`.
pub fn chroma(rgb: [f64; 3]) -> [f64; 2] {
    let [r, g, b] = rgb;
    [r - 0.5 * (g + b), HALF_SQRT_3 * (g - b)]
}

/// Chroma divided by `max(R, G, B) + 0.055`: the same for a surface at any exposure.
pub fn normalised_chroma(rgb: [f64; 3]) -> [f64; 2] {
    let c = chroma(rgb);
    let v = rgb[0].max(rgb[1]).max(rgb[2]) + SRGB_OFFSET;
    [c[0] / v, c[1] / v]
}

fn clamp01(x: f64) -> f64 {
    x.clamp(0.0, 1.0)
}

/// The cloth's light across a frame relative to the key colour's: one value per cell of a
/// `columns` x `rows` grid over the frame, bilinear between cell centres and constant beyond
/// the outer ones. [`ClothLevels::flat`] (every value 1) is the key's light everywhere, which
/// keys exactly as the frame-wide guard. A [`Keyer`] carries them
/// ([`Keyer::with_levels`]) for frames of the size whose [`grid`](Self::grid) they have.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClothLevels {
    columns: u32,
    rows: u32,
    /// Row-major, row 0 at the top, the first `columns * rows`; each finite and in
    /// [`MIN_LEVEL`, `MAX_LEVEL`].
    values: [f64; MAX_LEVEL_CELLS],
}

/// The dimmest and brightest the cloth's local light may be relative to the key's.
pub const MIN_LEVEL: f64 = 0.1;
pub const MAX_LEVEL: f64 = 4.0;
/// The largest grid: 16 x 12 cells (the key pass's uniform holds that many).
pub const MAX_LEVEL_COLUMNS: u32 = 16;
pub const MAX_LEVEL_ROWS: u32 = 12;
pub const MAX_LEVEL_CELLS: usize = (MAX_LEVEL_COLUMNS * MAX_LEVEL_ROWS) as usize;
/// A cell is at least this many pixels wide, so that a 32-pixel run of a row (the key pass's
/// unit of work) spans at most two of the grid's intervals.
pub const MIN_LEVEL_CELL: u32 = 32;

impl ClothLevels {
    /// The grid for `width` x `height` frames: as many cells as fit [`MAX_LEVEL_COLUMNS`] x
    /// [`MAX_LEVEL_ROWS`] and [`MIN_LEVEL_CELL`] pixels a cell, at least one.
    pub fn grid(width: u32, height: u32) -> (u32, u32) {
        (
            (width / MIN_LEVEL_CELL).clamp(1, MAX_LEVEL_COLUMNS),
            (height / MIN_LEVEL_CELL).clamp(1, MAX_LEVEL_ROWS),
        )
    }

    /// The key's light everywhere, on the grid of `width` x `height` frames.
    pub fn flat(width: u32, height: u32) -> Self {
        let (columns, rows) = Self::grid(width, height);
        Self {
            columns,
            rows,
            values: [1.0; MAX_LEVEL_CELLS],
        }
    }

    /// A grid of `columns` x `rows` values, each clamped into [`MIN_LEVEL`, `MAX_LEVEL`] (a
    /// value that is not finite becomes 1). `None` when the counts do not match or exceed the
    /// largest grid.
    pub fn new(columns: u32, rows: u32, values: Vec<f64>) -> Option<Self> {
        let fits =
            (1..=MAX_LEVEL_COLUMNS).contains(&columns) && (1..=MAX_LEVEL_ROWS).contains(&rows);
        if !fits || values.len() != (columns * rows) as usize {
            return None;
        }
        let mut cells = [1.0; MAX_LEVEL_CELLS];
        for (cell, v) in cells.iter_mut().zip(values) {
            *cell = if v.is_finite() {
                v.clamp(MIN_LEVEL, MAX_LEVEL)
            } else {
                1.0
            };
        }
        Some(Self {
            values: cells,
            columns,
            rows,
        })
    }

    pub fn columns(&self) -> u32 {
        self.columns
    }

    pub fn rows(&self) -> u32 {
        self.rows
    }

    /// The values, row-major from the top.
    pub fn values(&self) -> &[f64] {
        &self.values[..(self.columns * self.rows) as usize]
    }

    /// Whether these are the levels of `width` x `height` frames (their grid is that size's).
    pub fn fits(&self, width: u32, height: u32) -> bool {
        (self.columns, self.rows) == Self::grid(width, height)
    }

    /// The cloth's light at the centre of pixel (`x`, `y`) of a `width` x `height` frame.
    pub fn at(&self, x: u32, y: u32, width: u32, height: u32) -> f64 {
        // Grid coordinates of the pixel's centre: cell centres at whole numbers.
        let along = |p: u32, size: u32, cells: u32| {
            let c = (f64::from(p) + 0.5) * f64::from(cells) / f64::from(size) - 0.5;
            let c = c.clamp(0.0, f64::from(cells - 1));
            let i = (c.floor() as u32).min(cells.saturating_sub(2));
            (i, c - f64::from(i))
        };
        let (i, s) = along(x, width, self.columns);
        let (j, t) = along(y, height, self.rows);
        let value = |i: u32, j: u32| {
            let (i, j) = (i.min(self.columns - 1), j.min(self.rows - 1));
            self.values[(j * self.columns + i) as usize]
        };
        let top = value(i, j) * (1.0 - s) + value(i + 1, j) * s;
        let bottom = value(i, j + 1) * (1.0 - s) + value(i + 1, j + 1) * s;
        top * (1.0 - t) + bottom * t
    }
}

/// The linear light of a pixel whose brightest channel is `max` (encoded sRGB) relative to a
/// colour whose brightest channel is `level - 0.055`: `((max + 0.055) / level)^2.4`, exact
/// above the sRGB curve's linear toe (see the module documentation). `level` is
/// [`Keyer::key_level`] for the exposure relative to the key's.
pub fn exposure(max: f64, level: f64) -> f64 {
    ((max + SRGB_OFFSET) / level).powf(2.4)
}

/// Alpha of one pixel (encoded sRGB in [0, 1]) before speck clean-up.
pub fn pixel_alpha(keyer: &Keyer, rgb: [f64; 3]) -> f64 {
    pixel_alpha_lit(keyer, rgb, 1.0)
}

/// Alpha of one pixel where the cloth's local light is `level` of the key's (see
/// [`ClothLevels`]): the dark guard measures the pixel against that light.
pub fn pixel_alpha_lit(keyer: &Keyer, rgb: [f64; 3], level: f64) -> f64 {
    let params = keyer.params();
    let q = normalised_chroma(rgb);
    let k = keyer.key_chroma();
    let d = (q[0] - k[0]).hypot(q[1] - k[1]);
    let m = clamp01((d - params.similarity) / params.softness);
    let max = rgb[0].max(rgb[1]).max(rgb[2]);
    let min = rgb[0].min(rgb[1]).min(rgb[2]);
    let exposure = exposure(max, keyer.key_level()) / level;
    let real_below = DARK_REAL_FRACTION * params.dark;
    let t_dark = clamp01((exposure - real_below) / (params.dark - real_below));
    let t_bright = clamp01((params.bright - min) / GUARD_RAMP);
    1.0 - t_dark * t_bright * (1.0 - m)
}

/// One pixel with its key-coloured spill removed (encoded sRGB in [0, 1]).
pub fn despill(keyer: &Keyer, rgb: [f64; 3]) -> [f64; 3] {
    let [hx, hy] = keyer.hue();
    let c = chroma(rgb);
    let along = c[0] * hx + c[1] * hy;
    let across = -c[0] * hy + c[1] * hx;
    let spill = (along - across.abs() * INV_SQRT_3).max(0.0) * keyer.params().despill;
    let shift = [
        2.0 / 3.0 * hx,
        -hx / 3.0 + hy * INV_SQRT_3,
        -hx / 3.0 - hy * INV_SQRT_3,
    ];
    std::array::from_fn(|i| clamp01(rgb[i] - spill * shift[i]))
}

/// A value in [0, 1] as an 8-bit code, rounded to nearest (as WGSL's `pack4x8unorm`).
pub fn to_u8(x: f64) -> u8 {
    (clamp01(x) * 255.0 + 0.5).floor() as u8
}

/// The alpha bytes of an RGBA8 buffer: the matte of the GPU pass's output (255 = real).
pub fn alpha_bytes(rgba: &[u8]) -> Vec<u8> {
    rgba.chunks_exact(4).map(|px| px[3]).collect()
}

/// Which pixels [`clean_specks`] flips: for each pixel of the thresholded matte `real`, whether
/// at most one of its in-frame 8-neighbours agrees with it. All false below 2x2.
pub fn specks(width: u32, height: u32, real: &[bool]) -> Vec<bool> {
    let (w, h) = (width as usize, height as usize);
    let mut out = vec![false; real.len()];
    if w < 2 || h < 2 {
        return out;
    }
    for y in 0..h {
        for x in 0..w {
            let own = real[y * w + x];
            let mut agree = 0;
            for ny in y.saturating_sub(1)..=(y + 1).min(h - 1) {
                for nx in x.saturating_sub(1)..=(x + 1).min(w - 1) {
                    if (nx, ny) != (x, y) && real[ny * w + nx] == own {
                        agree += 1;
                    }
                }
            }
            out[y * w + x] = agree <= 1;
        }
    }
    out
}

/// Flips the specks of `matte` in place (see the module documentation); returns how many.
pub fn clean_specks(width: u32, height: u32, matte: &mut [f64]) -> usize {
    let real: Vec<bool> = matte.iter().map(|&a| a >= 0.5).collect();
    let flip = specks(width, height, &real);
    let mut flipped = 0;
    for ((alpha, &is_real), &speck) in matte.iter_mut().zip(&real).zip(&flip) {
        if speck {
            *alpha = if is_real { 0.0 } else { 1.0 };
            flipped += 1;
        }
    }
    flipped
}

/// A keyed frame: the matte and the despilled colour of every pixel.
#[derive(Debug, Clone, PartialEq)]
pub struct KeyedFrame {
    pub width: u32,
    pub height: u32,
    /// Alpha per pixel, row 0 at the top: 1 = real, 0 = key.
    pub matte: Vec<f64>,
    /// Encoded sRGB of each pixel with the spill removed, rounded to 8 bits.
    pub despilled: Vec<[u8; 3]>,
    /// Pixels the speck clean-up flipped.
    pub specks_removed: usize,
}

impl KeyedFrame {
    /// The matte as 8-bit grey, 255 = real.
    pub fn matte_u8(&self) -> Vec<u8> {
        self.matte.iter().map(|&a| to_u8(a)).collect()
    }
}

/// Checks that `rgba` holds a tightly packed `width` x `height` RGBA8 frame.
///
/// # Errors
/// [`KeyError::EmptyFrame`] or [`KeyError::FrameLength`].
pub fn check_frame(rgba: &[u8], width: u32, height: u32) -> Result<(), KeyError> {
    if width == 0 || height == 0 {
        return Err(KeyError::EmptyFrame { width, height });
    }
    let expected = width as usize * height as usize * 4;
    if rgba.len() != expected {
        return Err(KeyError::FrameLength {
            width,
            height,
            expected,
            actual: rgba.len(),
        });
    }
    Ok(())
}

/// Keys a tightly packed sRGB RGBA8 frame (alpha ignored) on the CPU in f64, the dark guard
/// measured against the cloth's local light where the keyer carries levels for this size.
///
/// # Errors
/// [`KeyError::EmptyFrame`] or [`KeyError::FrameLength`] for a buffer that is not such a frame.
pub fn key_frame(
    keyer: &Keyer,
    rgba: &[u8],
    width: u32,
    height: u32,
) -> Result<KeyedFrame, KeyError> {
    check_frame(rgba, width, height)?;
    let levels = keyer.levels_for(width, height);
    let pixels = rgba.chunks_exact(4).enumerate().map(|(i, px)| {
        let rgb = [px[0], px[1], px[2]].map(|c| f64::from(c) / 255.0);
        let (x, y) = ((i % width as usize) as u32, (i / width as usize) as u32);
        let level = levels.map_or(1.0, |l| l.at(x, y, width, height));
        (
            pixel_alpha_lit(keyer, rgb, level),
            despill(keyer, rgb).map(to_u8),
        )
    });
    let (mut matte, despilled): (Vec<f64>, Vec<[u8; 3]>) = pixels.unzip();
    let specks_removed = if keyer.params().clean_specks {
        clean_specks(width, height, &mut matte)
    } else {
        0
    };
    Ok(KeyedFrame {
        width,
        height,
        matte,
        despilled,
        specks_removed,
    })
}

#[cfg(test)]
mod tests {
    use mrdome_protocol::KeyColor;

    use super::super::params::KeyParams;
    use super::*;
    use crate::color::{decode_srgb8, encode_srgb8, linear_to_srgb, srgb_to_linear};

    fn keyer(rgb: [u8; 3]) -> Keyer {
        Keyer::new(KeyColor(rgb), KeyParams::default()).expect("a keyable colour")
    }

    #[test]
    fn normalised_chroma_does_not_move_when_the_light_on_the_cloth_changes() {
        for key in [[40, 190, 70], [30, 70, 200], [200, 40, 190], [240, 120, 20]] {
            let lit = key.map(decode_srgb8);
            let q = normalised_chroma(key.map(|c| f64::from(c) / 255.0));
            // Half and a third of the light: far more than a crease takes away.
            for k in [0.5, 0.33] {
                let dimmed = lit.map(|l| linear_to_srgb(k * l));
                let qd = normalised_chroma(dimmed);
                let moved = (q[0] - qd[0]).hypot(q[1] - qd[1]);
                assert!(moved < 0.02, "{key:?} at {k}: chroma moved {moved}");
            }
        }
    }

    #[test]
    fn key_is_zero_grey_is_one_and_the_ramp_is_linear() {
        let k = keyer([40, 190, 70]);
        assert_eq!(
            pixel_alpha(&k, [40, 190, 70].map(|c| f64::from(c) / 255.0)),
            0.0
        );
        assert_eq!(pixel_alpha(&k, [0.5; 3]), 1.0);
        // Black and white are real through the guards, whatever the key.
        assert_eq!(pixel_alpha(&k, [0.0; 3]), 1.0);
        assert_eq!(pixel_alpha(&k, [1.0; 3]), 1.0);
        // Cloth at half the key's light (KeyParams::dark) is still key; at 30 %, darker than
        // any cloth, it is real; halfway between, alpha is a half.
        let dim = |k: f64| {
            [40u8, 190, 70].map(|c| linear_to_srgb(k * srgb_to_linear(f64::from(c) / 255.0)))
        };
        assert!(pixel_alpha(&k, dim(0.51)) < 1e-9);
        assert_eq!(pixel_alpha(&k, dim(0.3)), 1.0);
        let halfway = pixel_alpha(&k, dim(0.425));
        assert!((halfway - 0.5).abs() < 1e-3, "{halfway}");
    }

    #[test]
    fn despill_removes_the_key_cast_and_keeps_brightness_and_other_hues() {
        // Pure green key: the spill is G - max(R, B), as the classic formula.
        let green = Keyer::new(KeyColor([0, 255, 0]), KeyParams::default()).expect("keyer");
        let shirt = [0.78, 0.85, 0.74];
        let out = despill(&green, shirt);
        assert!((out[1] - out[0].max(out[2])).abs() < 1e-12, "{out:?}");
        let sum = |c: [f64; 3]| c[0] + c[1] + c[2];
        assert!((sum(out) - sum(shirt)).abs() < 1e-12);
        // Skin under a green key, and grey: untouched.
        for px in [[0.8, 0.6, 0.5], [0.4, 0.4, 0.4]] {
            assert_eq!(despill(&green, px), px);
        }
        // Any key: a grey pixel with a cast of the key colour comes back grey.
        for key in [[40, 190, 70], [30, 70, 200], [200, 40, 190], [240, 120, 20]] {
            let k = keyer(key);
            let cast: [f64; 3] = std::array::from_fn(|i| 0.6 + 0.1 * (f64::from(key[i]) / 255.0));
            let out = despill(&k, cast);
            let spread = out[0].max(out[1]).max(out[2]) - out[0].min(out[1]).min(out[2]);
            assert!(spread < 0.03, "{key:?}: {cast:?} -> {out:?}");
        }
    }

    #[test]
    fn isolated_specks_flip_edges_and_thin_lines_stay() {
        let (w, h) = (7u32, 5u32);
        let mut real = vec![false; 35];
        real[7 + 1] = true; // a lone speck
        for y in 0..5 {
            real[y * 7 + 4] = true; // a vertical line one pixel wide
        }
        let flip = specks(w, h, &real);
        assert!(flip[8]);
        // The line stays but for its tips, which have one neighbour on the line.
        assert!((1..4).all(|y| !flip[y * 7 + 4]));
        assert!(flip[4] && flip[4 * 7 + 4]);
        assert_eq!(flip.iter().filter(|&&f| f).count(), 3);
        // A hole in a real region fills.
        let mut solid = vec![true; 35];
        solid[2 * 7 + 3] = false;
        let flip = specks(w, h, &solid);
        assert_eq!(flip.iter().filter(|&&f| f).count(), 1);
        assert!(flip[2 * 7 + 3]);
        // Never below 2x2.
        assert!(specks(1, 3, &[true, false, true]).iter().all(|&f| !f));
    }

    #[test]
    fn to_u8_rounds_like_pack4x8unorm() {
        assert_eq!(to_u8(0.5), 128);
        assert_eq!(to_u8(127.4 / 255.0), 127);
        assert_eq!(to_u8(-1.0), 0);
        assert_eq!(to_u8(2.0), 255);
        assert_eq!(to_u8(1.0), encode_srgb8(1.0));
    }
}
