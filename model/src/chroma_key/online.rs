//! The online cloth model: a user's key colour, the cloth's light across the frame and the dark
//! guard learned from their own frames as the session runs, so that a user who never
//! calibrates is keyed well on creased, unevenly lit cloth, and a change of light during a show
//! is followed.
//!
//! **What it learns.** The cloth's typical colour (per-channel medians, encoded sRGB: its
//! chroma at its median brightness, as [`calibrate`]'s key colour), the
//! cloth's light cell by cell over the frame ([`ClothLevels`]: the median exposure of the
//! cloth in each cell relative to the typical colour's; this is the headset light's fall-off),
//! and the darkest the cloth gets relative to that local light (the 0.5th percentile: the
//! depth of its creases). The dark guard is made from the last: `dark` is [`DARK_MARGIN`] of
//! it, within [`calibrate::DARK_MIN`] and [`calibrate::DARK_MAX`], measured against the local
//! light, so a crease's trough at the frame's dim edge is keyed while a dark jacket, darker than
//! any crease, stays real. The similarity, softness, despill and bright guard are the user's.
//! The chroma's spread measures ambiguity (below) but does not set the similarity: widening it
//! costs people's edges more than it gains on the cloth, and tightening it, which wins back
//! clothes near the key, costs motion-blurred edges (`BENCHMARKS.md`, "Chroma key").
//!
//! **From which pixels.** [`observe`] looks at every [`sample_step`]-th pixel of every
//! [`sample_step`]-th row (every 4th, or about [`MAX_SAMPLES_ACROSS`] across wider frames). A
//! sample is *cloth-like* when it has light enough for its chroma to
//! mean something (brightest channel at least [`calibrate::MIN_VALUE`]), is not near-white,
//! its normalised chroma is within `similarity + softness` of the current key, and it has at
//! least [`DARKEST_CLOTH`] of the cloth's local light as the model knows it: brightness is
//! asked only that loosely, so a crease the current guard calls real is still seen and the
//! guard can learn to key it, while a dark jacket under a cast of the key is not cloth. A
//! cloth-like sample counts only when every sample within [`CLEAR_PIXELS`] of it is cloth-like
//! too: clear of anything that is not cloth (a person,
//! a table, the soft ring around them). A frame with fewer than [`MIN_COUNTED_FRACTION`] of its
//! samples counted teaches nothing; a cell with fewer than [`MIN_CELL_SAMPLES`] keeps its light.
//!
//! **How fast.** The first [`WARM_UP_FRAMES`] observations are averaged with equal weights (the
//! hello's key colour only seeds which samples look like cloth); after that each observation
//! moves the model by [`RATE`] of the way, so a change of light is 96 % followed after 30
//! frames (2 s at 15 fps) and no one frame moves it more than a tenth of the way. A person
//! standing still teaches it nothing: their pixels, and those around them, never count.
//!
//! **Ambiguity.** Where a person wears the key's colour, colour alone cannot tell their clothes
//! from the cloth, and the matte loses them. The model makes that visible: once it has seen the
//! cloth, it knows how far the cloth's own chroma wanders from the key (its
//! [spread](ClothModel::spread)). A sample the key takes for cloth (cloth-like, as above) whose
//! chroma is farther from the key than [`AMBIGUITY_MARGIN`] times that spread (and at least
//! [`AMBIGUITY_FLOOR`]) is a colour the cloth does not have, keyed because it is near the key:
//! a jacket that matches the user's light. It counts when most of the samples around it are
//! such too ([`AMBIGUITY_AROUND`] of the 3 x 3), so that the mixed pixels along every edge, a
//! pixel or two wide, do not. [`Observation::ambiguous`] is the fraction of the frame's samples
//! that count, which the server reports with each frame and in its metrics. Those samples are
//! not learned from either, so that a visitor in such a jacket does not teach the model their
//! colour; unless they are most of the cloth-like samples, which is the cloth's own colour
//! moving (a change of light), and is followed.
//!
//! [`ClothModel`] is the state; [`observe`] is a pure function of a frame and the model's
//! keyer, levels and spread, so the server computes it where the frame is decoded and folds it
//! into the user's model afterwards.

use mrdome_protocol::KeyColor;
use serde::Serialize;

use super::calibrate::{self, Calibration};
use super::matte::{self, ClothLevels, GUARD_RAMP, SRGB_OFFSET, check_frame};
use super::params::{KeyError, Keyer};

/// Pixels between samples, across and down.
pub const SAMPLE_STEP: u32 = 4;
/// Pixels (each way) around a counted sample within which every sample must be cloth-like.
pub const CLEAR_PIXELS: u32 = 12;
/// At most this many samples across a frame (see [`sample_step`]).
pub const MAX_SAMPLES_ACROSS: u32 = 128;
/// Observations averaged with equal weights before the model moves at [`RATE`].
pub const WARM_UP_FRAMES: u32 = 10;
/// The fraction of the way to each observation the model moves after its warm-up.
pub const RATE: f64 = 0.1;
/// Frames with fewer of their samples counted than this teach nothing.
pub const MIN_COUNTED_FRACTION: f64 = 0.02;
/// Nothing with less than this of the cloth's local light is taken for cloth.
pub const DARKEST_CLOTH: f64 = 0.2;
/// `dark` is this fraction of the darkest cloth seen, relative to its local light: a margin
/// below the creases' deepest troughs (chosen on the creased set's tuning half, over 0.8 and
/// 1.0).
pub const DARK_MARGIN: f64 = 0.9;
/// Counted samples a cell needs for its light to be measured.
pub const MIN_CELL_SAMPLES: usize = 8;
/// A sample is ambiguous when its chroma is farther from the key than this many times the
/// cloth's spread ...
pub const AMBIGUITY_MARGIN: f64 = 1.25;
/// ... and than this (normalised chroma): JPEG's chroma noise on a cloth of one flat colour.
pub const AMBIGUITY_FLOOR: f64 = 0.06;
/// An ambiguous sample counts when at least this many of the 3 x 3 samples around it (itself
/// included, the frame's edge clipping the window) are ambiguous.
pub const AMBIGUITY_AROUND: usize = 5;

/// What one frame shows: of the cloth, and of colours the key takes for it that the cloth does
/// not have.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Observation {
    /// `None` when too few samples count as cloth.
    pub cloth: Option<ClothObservation>,
    /// The fraction of the frame's samples that are ambiguous (see the module documentation);
    /// `None` when the cloth's spread is not yet known.
    pub ambiguous: Option<f64>,
}

/// What one frame shows of the cloth.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ClothObservation {
    /// Per-channel medians of the counted samples, encoded sRGB in [0, 1].
    pub colour: [f64; 3],
    /// 99th percentile of the counted samples' normalised-chroma distance from `colour`'s.
    pub spread_p99: f64,
    /// Per cell of the frame's [`ClothLevels::grid`], row-major: the median exposure of its
    /// counted samples relative to `colour`'s (linear light of the brightest channel), or
    /// `None` where too few counted.
    pub levels: Vec<Option<f64>>,
    pub columns: u32,
    pub rows: u32,
    /// 0.5th percentile of the counted samples' exposure relative to their cell's light.
    pub darkest: f64,
    /// Samples counted, of those taken.
    pub counted: usize,
    pub samples: usize,
}

/// The exposure of every 8-bit brightest-channel code relative to a level `max + 0.055`
/// (encoded): `((code / 255 + 0.055) / level)^2.4`, the ratio of their linear light.
fn exposures(level: f64) -> [f64; 256] {
    std::array::from_fn(|code| matte::exposure(code as f64 / 255.0, level))
}

/// Nearest-rank quantile of unsorted values (`p` in [0, 1]), reordering them; the values are
/// not empty.
fn select_quantile(values: &mut [f64], p: f64) -> f64 {
    let rank = ((p * values.len() as f64).ceil() as usize).clamp(1, values.len()) - 1;
    *values.select_nth_unstable_by(rank, f64::total_cmp).1
}

/// Pixels between samples for `width`-pixel frames: [`SAMPLE_STEP`], or more on frames wider
/// than [`MAX_SAMPLES_ACROSS`] samples would cover, so that a frame costs the same to observe
/// at any size.
pub fn sample_step(width: u32) -> u32 {
    SAMPLE_STEP.max(width.div_ceil(MAX_SAMPLES_ACROSS))
}

/// What `rgba` shows of the cloth and of ambiguous colours, given the keyer in force, the
/// cloth's light it carries for this size, and the cloth's `spread` where the model knows it
/// ([`ClothModel::known_spread`]); see the module documentation.
///
/// # Errors
/// [`KeyError::EmptyFrame`] or [`KeyError::FrameLength`] for a buffer that is not a tightly
/// packed `width` x `height` RGBA8 frame.
pub fn observe(
    keyer: &Keyer,
    spread: Option<f64>,
    rgba: &[u8],
    width: u32,
    height: u32,
) -> Result<Observation, KeyError> {
    check_frame(rgba, width, height)?;
    let flat = ClothLevels::flat(width, height);
    let levels = keyer.levels_for(width, height).unwrap_or(&flat);
    let step = sample_step(width);
    let (sw, sh) = (
        width.div_ceil(step) as usize,
        height.div_ceil(step) as usize,
    );
    let params = keyer.params();
    let reach = params.similarity + params.softness;
    let key = keyer.key_chroma();
    let to_key = exposures(keyer.key_level());
    let min_code = (calibrate::MIN_VALUE * 255.0).ceil() as u8;
    let bright = params.bright - GUARD_RAMP;
    let pixel = |sx: usize, sy: usize| -> (u32, u32, [u8; 3]) {
        let (x, y) = (sx as u32 * step, sy as u32 * step);
        let i = (y as usize * width as usize + x as usize) * 4;
        (x, y, [rgba[i], rgba[i + 1], rgba[i + 2]])
    };
    let grid = || (0..sh).flat_map(|sy| (0..sw).map(move |sx| (sx, sy)));
    // Beyond this distance from the key a cloth-like sample is ambiguous.
    let beyond = spread.map(|s| (AMBIGUITY_MARGIN * s).max(AMBIGUITY_FLOOR));
    // Whether each sample is cloth-like, and whether it is ambiguous.
    let (cloth_like, far): (Vec<bool>, Vec<bool>) = grid()
        .map(|(sx, sy)| {
            let (x, y, px) = pixel(sx, sy);
            let max = px[0].max(px[1]).max(px[2]);
            if max < min_code || f64::from(px[0].min(px[1]).min(px[2])) / 255.0 >= bright {
                return (false, false);
            }
            let q = matte::normalised_chroma(px.map(|c| f64::from(c) / 255.0));
            let d = (q[0] - key[0]).hypot(q[1] - key[1]);
            let like = d < reach
                && to_key[usize::from(max)] >= DARKEST_CLOTH * levels.at(x, y, width, height);
            (like, like && beyond.is_some_and(|b| d > b))
        })
        .unzip();
    let samples = sw * sh;
    let patches = most_around(&far, sw, sh);
    let in_patches = patches.iter().filter(|&&a| a).count();
    // Ambiguous patches are not learned from, unless they are most of what looks like cloth:
    // then it is the cloth's colour that has moved.
    let like = cloth_like.iter().filter(|&&c| c).count();
    let learn_from: Vec<bool> = if 2 * in_patches < like {
        cloth_like
            .iter()
            .zip(&patches)
            .map(|(&c, &a)| c && !a)
            .collect()
    } else {
        cloth_like
    };
    Ok(Observation {
        cloth: cloth(&learn_from, (sw, sh), step, &pixel, width, height),
        ambiguous: beyond.map(|_| in_patches as f64 / samples as f64),
    })
}

/// What the cloth-like samples (`cloth_like`, `sw` x `sh` of them, `step` pixels apart; `pixel`
/// gives each one's position and colour) clear of everything else show of the cloth; `None`
/// when too few are.
fn cloth(
    cloth_like: &[bool],
    (sw, sh): (usize, usize),
    step: u32,
    pixel: &dyn Fn(usize, usize) -> (u32, u32, [u8; 3]),
    width: u32,
    height: u32,
) -> Option<ClothObservation> {
    let grid = || (0..sh).flat_map(|sy| (0..sw).map(move |sx| (sx, sy)));
    let radius = CLEAR_PIXELS.div_ceil(step) as usize;
    let clear = clear_of_others(cloth_like, sw, sh, radius);
    let counted: Vec<(u32, u32, [u8; 3])> = grid()
        .filter(|&(sx, sy)| clear[sy * sw + sx])
        .map(|(sx, sy)| pixel(sx, sy))
        .collect();
    let samples = sw * sh;
    if counted.is_empty() || (counted.len() as f64) < MIN_COUNTED_FRACTION * samples as f64 {
        return None;
    }
    // Per-channel medians by counting: the values are 8-bit codes.
    let colour: [f64; 3] = std::array::from_fn(|c| {
        let mut histogram = [0usize; 256];
        for (_, _, px) in &counted {
            histogram[usize::from(px[c])] += 1;
        }
        let rank = counted.len().div_ceil(2);
        let mut seen = 0;
        let code = histogram
            .iter()
            .position(|&n| {
                seen += n;
                seen >= rank
            })
            .unwrap_or(255);
        code as f64 / 255.0
    });
    let centre = matte::normalised_chroma(colour);
    let to_typical = exposures(colour[0].max(colour[1]).max(colour[2]) + SRGB_OFFSET);
    let (columns, rows) = ClothLevels::grid(width, height);
    let cell_of = |x: u32, y: u32| {
        let i = (x * columns / width).min(columns - 1);
        let j = (y * rows / height).min(rows - 1);
        (j * columns + i) as usize
    };
    let mut cells: Vec<Vec<f64>> = vec![Vec::new(); (columns * rows) as usize];
    let mut spread = Vec::with_capacity(counted.len());
    for &(x, y, px) in &counted {
        let q = matte::normalised_chroma(px.map(|c| f64::from(c) / 255.0));
        spread.push((q[0] - centre[0]).hypot(q[1] - centre[1]));
        cells[cell_of(x, y)].push(to_typical[usize::from(px[0].max(px[1]).max(px[2]))]);
    }
    let measured: Vec<Option<f64>> = cells
        .iter_mut()
        .map(|cell| (cell.len() >= MIN_CELL_SAMPLES).then(|| select_quantile(cell, 0.5)))
        .collect();
    // The darkest cloth relative to the light this frame shows around it, cells it did not
    // measure taking their nearest measured neighbour's.
    let local = ClothLevels::new(columns, rows, fill_nearest(&measured, columns, rows))?;
    let mut relative: Vec<f64> = counted
        .iter()
        .map(|&(x, y, px)| {
            to_typical[usize::from(px[0].max(px[1]).max(px[2]))] / local.at(x, y, width, height)
        })
        .collect();
    Some(ClothObservation {
        colour,
        spread_p99: select_quantile(&mut spread, 0.99),
        levels: measured,
        columns,
        rows,
        darkest: select_quantile(&mut relative, 0.005),
        counted: counted.len(),
        samples,
    })
}

/// Every cell's value, those without one taking the nearest cell's that has one (grid
/// distance, ties to the first in row-major order); 1 for all when none has.
fn fill_nearest(cells: &[Option<f64>], columns: u32, rows: u32) -> Vec<f64> {
    let known: Vec<(i64, i64, f64)> = cells
        .iter()
        .enumerate()
        .filter_map(|(i, v)| {
            v.map(|v| ((i as u32 % columns) as i64, (i as u32 / columns) as i64, v))
        })
        .collect();
    (0..rows as i64)
        .flat_map(|j| (0..columns as i64).map(move |i| (i, j)))
        .map(|(i, j)| {
            known
                .iter()
                .min_by_key(|(x, y, _)| (x - i).pow(2) + (y - j).pow(2))
                .map_or(1.0, |&(_, _, v)| v)
        })
        .collect()
}

/// Which cells of a `w` x `h` grid are set and have at least [`AMBIGUITY_AROUND`] set among
/// the 3 x 3 cells around them (themselves included, clipped at the grid's edges).
fn most_around(set: &[bool], w: usize, h: usize) -> Vec<bool> {
    let mut out = vec![false; set.len()];
    for y in 0..h {
        for x in 0..w {
            if !set[y * w + x] {
                continue;
            }
            let around: usize = (y.saturating_sub(1)..(y + 2).min(h))
                .flat_map(|ny| (x.saturating_sub(1)..(x + 2).min(w)).map(move |nx| (nx, ny)))
                .map(|(nx, ny)| usize::from(set[ny * w + nx]))
                .sum();
            out[y * w + x] = around >= AMBIGUITY_AROUND;
        }
    }
    out
}

/// Which cells of a `w` x `h` grid are set and have every cell within `radius` (a square,
/// clipped at the grid's edges) set too: a separable erosion.
fn clear_of_others(set: &[bool], w: usize, h: usize, radius: usize) -> Vec<bool> {
    let erode = |line: &[bool]| -> Vec<bool> {
        // Prefix counts of unset cells: a window is clear when it holds none.
        let mut unset = vec![0usize; line.len() + 1];
        for (i, &s) in line.iter().enumerate() {
            unset[i + 1] = unset[i] + usize::from(!s);
        }
        (0..line.len())
            .map(|i| {
                let (lo, hi) = (i.saturating_sub(radius), (i + radius + 1).min(line.len()));
                unset[hi] == unset[lo]
            })
            .collect()
    };
    let rows: Vec<bool> = set.chunks_exact(w).flat_map(erode).collect();
    let mut out = vec![false; set.len()];
    for x in 0..w {
        let column: Vec<bool> = (0..h).map(|y| rows[y * w + x]).collect();
        for (y, c) in erode(&column).into_iter().enumerate() {
            out[y * w + x] = c;
        }
    }
    out
}

/// Where a model's settings came from, as the `key` message reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelPhase {
    /// No frame has shown enough cloth yet: the hello's key colour and the defaults.
    Seeded,
    /// Fewer than [`WARM_UP_FRAMES`] observations, averaged.
    WarmingUp,
    /// Following the cloth at [`RATE`] per observation.
    Tracking,
}

/// One user's cloth model.
#[derive(Debug, Clone, PartialEq)]
pub struct ClothModel {
    /// The keyer the model started from: its settings but `dark` are the model's.
    seed: Keyer,
    colour: [f64; 3],
    spread_p99: f64,
    darkest: f64,
    /// The cloth's light per cell, and whether any frame has measured it.
    levels: Vec<f64>,
    measured: Vec<bool>,
    columns: u32,
    rows: u32,
    /// Observations folded in since the seed (or the calibration).
    observed: u64,
    /// The keyer these make, with the levels, kept when they would make none (a colour drifted
    /// to grey).
    keyer: Keyer,
}

impl ClothModel {
    /// A model seeded by `keyer`: until frames show cloth, it keys with `keyer` exactly and
    /// the frame-wide guard.
    pub fn new(keyer: Keyer) -> Self {
        Self {
            seed: keyer,
            colour: keyer.color().0.map(|c| f64::from(c) / 255.0),
            spread_p99: 0.0,
            darkest: keyer.params().dark / DARK_MARGIN,
            levels: Vec::new(),
            measured: Vec::new(),
            columns: 0,
            rows: 0,
            observed: 0,
            keyer,
        }
    }

    /// A model reset from one frame of bare cloth (`calibrate_key`): `keyer`, the key colour
    /// and settings made from `found`, with the frame-wide guard, observing from there on as a
    /// model after its warm-up does.
    pub fn calibrated(keyer: Keyer, found: &Calibration) -> Self {
        Self {
            observed: u64::from(WARM_UP_FRAMES),
            darkest: found.exposure_p0_5,
            spread_p99: found.spread_p99,
            ..Self::new(keyer)
        }
    }

    /// The keyer in force, with the cloth's light across frames of the size last observed
    /// ([`Keyer::levels_for`]).
    pub fn keyer(&self) -> &Keyer {
        &self.keyer
    }

    pub fn phase(&self) -> ModelPhase {
        match self.observed {
            0 => ModelPhase::Seeded,
            n if n < u64::from(WARM_UP_FRAMES) => ModelPhase::WarmingUp,
            _ => ModelPhase::Tracking,
        }
    }

    /// Observations folded in.
    pub fn observed(&self) -> u64 {
        self.observed
    }

    /// The darkest the cloth has been seen, relative to its local light: what `dark` is made
    /// from.
    pub fn darkest(&self) -> f64 {
        self.darkest
    }

    /// How far the cloth's chroma wanders from its typical colour (99th percentile).
    pub fn spread(&self) -> f64 {
        self.spread_p99
    }

    /// The spread once a frame (or a calibration) has shown the cloth: what [`observe`] measures
    /// ambiguity against.
    pub fn known_spread(&self) -> Option<f64> {
        (self.observed > 0).then_some(self.spread_p99)
    }

    /// Observes a frame with the model's own keyer, levels and spread and folds what it shows of
    /// the cloth in; returns the observation and whether the keyer or the levels changed.
    ///
    /// # Errors
    /// As [`observe`].
    pub fn learn(
        &mut self,
        rgba: &[u8],
        width: u32,
        height: u32,
    ) -> Result<(Observation, bool), KeyError> {
        let seen = observe(&self.keyer, self.known_spread(), rgba, width, height)?;
        let changed = seen.cloth.as_ref().is_some_and(|cloth| self.update(cloth));
        Ok((seen, changed))
    }

    /// Folds one observation in (see the module documentation); returns whether the keyer or
    /// the levels changed.
    pub fn update(&mut self, seen: &ClothObservation) -> bool {
        let weight = if self.observed < u64::from(WARM_UP_FRAMES) {
            1.0 / (self.observed as f64 + 1.0)
        } else {
            RATE
        };
        let toward = |from: f64, to: f64| from + weight * (to - from);
        self.colour = std::array::from_fn(|c| toward(self.colour[c], seen.colour[c]));
        self.spread_p99 = toward(self.spread_p99, seen.spread_p99);
        self.darkest = toward(self.darkest, seen.darkest);
        if (self.columns, self.rows) != (seen.columns, seen.rows) {
            // Frames of another size: the light is learned afresh on their grid.
            (self.columns, self.rows) = (seen.columns, seen.rows);
            self.levels = vec![1.0; seen.levels.len()];
            self.measured = vec![false; seen.levels.len()];
        }
        let filled = fill_nearest(&seen.levels, seen.columns, seen.rows);
        for (i, (&value, own)) in filled.iter().zip(&seen.levels).enumerate() {
            // A cell the frame did not measure keeps its light, unless it never had one.
            if own.is_some() || !self.measured[i] {
                let w = if self.measured[i] { weight } else { 1.0 };
                self.levels[i] += w * (value - self.levels[i]);
            }
            self.measured[i] |= own.is_some();
        }
        self.observed += 1;
        let key = KeyColor(self.colour.map(matte::to_u8));
        let params = super::params::KeyParams {
            dark: (DARK_MARGIN * self.darkest).clamp(calibrate::DARK_MIN, calibrate::DARK_MAX),
            ..*self.seed.params()
        };
        let lit = ClothLevels::new(self.columns, self.rows, self.levels.clone());
        match Keyer::new(key, params) {
            Ok(keyer) if keyer.with_levels(lit) != self.keyer => {
                self.keyer = keyer.with_levels(lit);
                true
            }
            _ => false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::chroma_key::KeyParams;

    #[test]
    fn an_ambiguous_sample_counts_where_most_of_its_window_is_ambiguous() {
        // 6 x 4: a 3 x 3 block at the top left, and a line one sample wide down column 5.
        let mut set = vec![false; 24];
        for (x, y) in (0..3).flat_map(|x| (0..3).map(move |y| (x, y))) {
            set[y * 6 + x] = true;
        }
        for y in 0..4 {
            set[y * 6 + 5] = true;
        }
        let most = most_around(&set, 6, 4);
        let counted: Vec<usize> = (0..24).filter(|&i| most[i]).collect();
        // In the block, the samples with 5 or more of their window set: the middle (9), the
        // middles of its sides (6, or 6 clipped by the frame: 0 + 1, 6 + 0, 6 + 2, 12 + 1);
        // the corners have 4; the line never more than 3.
        assert_eq!(counted, vec![1, 6, 7, 8, 13]);
        assert!(most_around(&[true; 1], 1, 1).iter().all(|&m| !m));
    }

    #[test]
    fn an_ambiguous_patch_is_not_learned_from_and_the_cloth_moving_is_followed() {
        let keyer = Keyer::new(KeyColor::new(0, 150, 70), KeyParams::default()).expect("keyer");
        let mut model = ClothModel::new(keyer);
        let (w, h) = (64u32, 48u32);
        let cloth = [0u8, 150, 70, 255].repeat((w * h) as usize);
        for _ in 0..WARM_UP_FRAMES {
            model.learn(&cloth, w, h).expect("frame");
        }
        assert_eq!(model.known_spread(), Some(0.0));
        // A jacket of a green near the cloth's over two fifths of the frame, for 2 s of frames:
        // its interior is as clear of anything else as the cloth, but it is ambiguous, so the
        // cloth's spread stays the cloth's (learned from it, the jacket's distance from the key
        // would be the spread: more than 1 % of the samples).
        let mut jacket = cloth.clone();
        for y in 0..h {
            for x in 0..(w * 2 / 5) {
                let i = ((y * w + x) * 4) as usize;
                jacket[i..i + 3].copy_from_slice(&[0, 150, 40]);
            }
        }
        for _ in 0..30 {
            let (seen, _) = model.learn(&jacket, w, h).expect("frame");
            assert!(seen.ambiguous.expect("measured") > 0.3, "{seen:?}");
        }
        assert!(model.spread() < 0.01, "{}", model.spread());
        assert_eq!(model.keyer().color(), KeyColor::new(0, 150, 70));
        // The whole cloth turning that colour (the light on it changed) is most of what looks
        // like cloth: followed.
        let turned = [0u8, 150, 40, 255].repeat((w * h) as usize);
        for _ in 0..30 {
            model.learn(&turned, w, h).expect("frame");
        }
        let blue = model.keyer().color().0[2];
        assert!(blue <= 42, "{}", model.keyer().color());
    }

    #[test]
    fn erosion_keeps_only_cells_whose_whole_window_is_set() {
        // 7 x 3, one unset cell at (3, 1).
        let mut set = vec![true; 21];
        set[7 + 3] = false;
        let clear = clear_of_others(&set, 7, 3, 1);
        for y in 0..3 {
            for x in 0..7 {
                let near = (2..=4).contains(&x);
                assert_eq!(clear[y * 7 + x], !near, "({x}, {y})");
            }
        }
        assert!(clear_of_others(&[true; 4], 2, 2, 5).iter().all(|&c| c));
    }

    #[test]
    fn frames_of_any_size_and_content_teach_a_model_that_keys_them() {
        let seed = Keyer::new(KeyColor::new(50, 190, 80), KeyParams::default()).expect("keyer");
        let mut rng = crate::rng::SplitMix64::new(17);
        let mut model = ClothModel::new(seed);
        for _ in 0..200 {
            let (w, h) = (
                1 + (rng.next_u64() % 90) as u32,
                1 + (rng.next_u64() % 70) as u32,
            );
            // Cloth at any light, with noise of every colour where the draw says so.
            let noise = rng.next_f64();
            let rgba: Vec<u8> = (0..w * h)
                .flat_map(|_| {
                    let v = rng.next_u64();
                    if rng.next_f64() < noise {
                        [v as u8, (v >> 8) as u8, (v >> 16) as u8, 255]
                    } else {
                        let k = rng.range(0.05, 1.3);
                        let c = [50u8, 190, 80].map(|c| (f64::from(c) * k).min(255.0) as u8);
                        [c[0], c[1], c[2], 255]
                    }
                })
                .collect();
            model.learn(&rgba, w, h).expect("a whole frame");
            let keyed = matte::key_frame(model.keyer(), &rgba, w, h).expect("keyed");
            assert!(
                keyed.matte.iter().all(|a| (0.0..=1.0).contains(a)),
                "{w}x{h}"
            );
            assert!(model.keyer().params().validate().is_ok());
            if let Some(levels) = model.keyer().levels() {
                assert!(
                    levels
                        .values()
                        .iter()
                        .all(|v| v.is_finite() && *v >= matte::MIN_LEVEL)
                );
            }
        }
        assert!(model.observed() > 0, "no frame taught anything");
    }

    #[test]
    fn a_model_without_frames_is_its_seed_and_a_grey_frame_teaches_nothing() {
        let keyer = Keyer::new(KeyColor::new(50, 190, 80), KeyParams::default()).expect("keyer");
        let mut model = ClothModel::new(keyer);
        assert_eq!(model.keyer(), &keyer);
        assert_eq!(model.phase(), ModelPhase::Seeded);
        let grey = [128u8, 128, 128, 255].repeat(64 * 48);
        assert_eq!(
            observe(&keyer, None, &grey, 64, 48).expect("frame"),
            Observation {
                cloth: None,
                ambiguous: None
            }
        );
        assert!(matches!(
            observe(&keyer, None, &grey, 64, 47),
            Err(KeyError::FrameLength { .. })
        ));
        assert!(!model.learn(&grey, 64, 48).expect("frame").1);
        assert_eq!(model.known_spread(), None);
        // A frame of cloth: the warm-up takes it whole.
        let cloth = [60u8, 180, 90, 255].repeat(64 * 48);
        let seen = observe(&keyer, None, &cloth, 64, 48)
            .expect("frame")
            .cloth
            .expect("cloth");
        assert_eq!(seen.counted, seen.samples);
        assert!(model.update(&seen));
        assert!(model.keyer().levels_for(64, 48).is_some());
        assert!(model.keyer().levels_for(640, 480).is_none());
        assert_eq!(model.keyer().color(), KeyColor::new(60, 180, 90));
        assert_eq!(model.phase(), ModelPhase::WarmingUp);
        // The cloth's own colour, now that its spread is known, is not ambiguous.
        assert_eq!(model.known_spread(), Some(0.0));
        let (again, _) = model.learn(&cloth, 64, 48).expect("frame");
        assert_eq!(again.ambiguous, Some(0.0));
    }
}
