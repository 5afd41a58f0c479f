//! Calibration: the key colour and settings for one user, estimated from one frame of their
//! bare cloth under their headset light.
//!
//! Only *usable* pixels count: not near-white (the bright guard would call them real anyway)
//! and not nearly black (brightest channel under 0.1, where chroma is noise). With robust
//! statistics throughout, a hand or a lamp in a corner of the frame does not move the result:
//!
//! - the key colour is the per-channel median of the usable pixels (channels rise and fall
//!   together with the light, so this is the cloth's colour at its median brightness);
//! - the similarity is `SIMILARITY_PER_SPREAD` times the 99th percentile of the pixels' chroma
//!   distance from that key (how far the cloth's own chroma wanders with noise, JPEG and hue
//!   drift), but never below the default: the default is set by edges, not by the cloth (a
//!   pixel half cloth, half grey shirt sits about half-way between the key and grey, and the
//!   matte should cross 0.5 there), so calibration only widens it for noisy cloth, up to
//!   `SIMILARITY_MAX`, and never so far that grey would be keyed;
//! - `dark` is 90 % of the exposure of the darkest 0.5 % of the cloth relative to the key (so
//!   the darkest creases stay key), within `[DARK_MIN, DARK_MAX]`. The cap: a pixel half
//!   covered by something black over cloth at the key's light has an exposure of 0.5, plus a
//!   little spill; above `dark` = 0.65 such half-covered edge pixels would count as fully real.
//!
//! Softness, despill, the bright guard and speck clean-up keep their defaults. A cloth without
//! chroma is refused the way a key colour without chroma is ([`KeyError::NoChroma`]).

use mrdome_protocol::KeyColor;
use serde::Serialize;

use super::matte::{self, check_frame};
use super::params::{KeyError, KeyParams, Keyer};

/// Pixels whose brightest channel (encoded sRGB) is below this are not used.
pub const MIN_VALUE: f64 = 0.1;
/// At least this fraction of the frame must be usable.
pub const MIN_USABLE_FRACTION: f64 = 0.25;
/// Similarity per unit of the cloth's 99th-percentile chroma spread.
pub const SIMILARITY_PER_SPREAD: f64 = 3.5;
pub const SIMILARITY_MAX: f64 = 0.4;
pub const DARK_MIN: f64 = 0.2;
pub const DARK_MAX: f64 = 0.65;

/// What calibration found.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Calibration {
    pub key: KeyColor,
    /// [`KeyParams::default`] with `similarity` and `dark` estimated.
    pub params: KeyParams,
    /// Pixels used, of the frame's.
    pub usable_pixels: usize,
    pub total_pixels: usize,
    /// Median and 99th percentile of the usable pixels' chroma distance from the key.
    pub spread_median: f64,
    pub spread_p99: f64,
    /// Exposure (linear light relative to the key) of the darkest 0.5 % of the cloth.
    pub exposure_p0_5: f64,
}

impl Calibration {
    /// The keyer these settings make.
    ///
    /// # Errors
    /// As [`Keyer::new`]; calibration has already checked these settings, so only a caller
    /// that changed them meets an error.
    pub fn keyer(&self) -> Result<Keyer, KeyError> {
        Keyer::new(self.key, self.params)
    }
}

/// Nearest-rank quantile of sorted values (`p` in [0, 1]); the values are not empty.
pub(super) fn quantile(sorted: &[f64], p: f64) -> f64 {
    let rank = (p * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

fn median_u8(values: &mut [u8]) -> u8 {
    values.sort_unstable();
    values[values.len() / 2]
}

/// The settings for cloth of the key colour `key` (the settings in `key` do not matter) whose
/// chroma wanders `spread_p99` from the key (99th percentile) and whose darkest 0.5 % has
/// `exposure_p0_5` of the key's light: `base` with `similarity` widened (never below `base`'s)
/// and `dark` estimated, as the module documentation says.
pub fn settings(key: &Keyer, spread_p99: f64, exposure_p0_5: f64, base: &KeyParams) -> KeyParams {
    let k = key.key_chroma();
    let chroma = k[0].hypot(k[1]);
    // Keep grey fully real: similarity + softness must stay below the key's chroma.
    let similarity = (SIMILARITY_PER_SPREAD * spread_p99)
        .clamp(base.similarity, SIMILARITY_MAX.max(base.similarity))
        .min(0.9 * chroma - base.softness)
        .max(0.0);
    KeyParams {
        similarity,
        dark: (0.9 * exposure_p0_5).clamp(DARK_MIN, DARK_MAX),
        ..*base
    }
}

/// Estimates the key colour and settings from a tightly packed RGBA8 frame of bare cloth. With
/// `key` given, that colour is kept and only the settings are estimated around it.
///
/// # Errors
/// [`KeyError::EmptyFrame`] or [`KeyError::FrameLength`] for a buffer that is not such a frame,
/// [`KeyError::TooFewCalibrationPixels`] when too little of it is lit cloth, and
/// [`KeyError::NoChroma`] or [`KeyError::TooDark`] when the cloth cannot be keyed.
pub fn calibrate(
    rgba: &[u8],
    width: u32,
    height: u32,
    key: Option<KeyColor>,
) -> Result<Calibration, KeyError> {
    check_frame(rgba, width, height)?;
    let defaults = KeyParams::default();
    let usable: Vec<[u8; 3]> = rgba
        .chunks_exact(4)
        .map(|px| [px[0], px[1], px[2]])
        .filter(|px| {
            let max = f64::from(px[0].max(px[1]).max(px[2])) / 255.0;
            let min = f64::from(px[0].min(px[1]).min(px[2])) / 255.0;
            max >= MIN_VALUE && min < defaults.bright - matte::GUARD_RAMP
        })
        .collect();
    let total = rgba.len() / 4;
    let needed = ((total as f64 * MIN_USABLE_FRACTION).ceil() as usize).max(1);
    if usable.len() < needed {
        return Err(KeyError::TooFewCalibrationPixels {
            usable: usable.len(),
            total,
            needed,
        });
    }
    let key = key.unwrap_or_else(|| {
        KeyColor(std::array::from_fn(|c| {
            let mut channel: Vec<u8> = usable.iter().map(|px| px[c]).collect();
            median_u8(&mut channel)
        }))
    });
    // Checks the key itself (chroma, brightness) with settings that cannot reach grey.
    let probe = Keyer::new(
        key,
        KeyParams {
            similarity: 0.0,
            softness: super::params::MIN_SOFTNESS,
            ..defaults
        },
    )?;
    let k = probe.key_chroma();
    let (mut spread, mut exposure): (Vec<f64>, Vec<f64>) = usable
        .iter()
        .map(|px| {
            let rgb = px.map(|c| f64::from(c) / 255.0);
            let q = matte::normalised_chroma(rgb);
            let max = rgb[0].max(rgb[1]).max(rgb[2]);
            (
                (q[0] - k[0]).hypot(q[1] - k[1]),
                matte::exposure(max, probe.key_level()),
            )
        })
        .unzip();
    spread.sort_by(f64::total_cmp);
    exposure.sort_by(f64::total_cmp);
    let spread_p99 = quantile(&spread, 0.99);
    let exposure_p0_5 = quantile(&exposure, 0.005);
    let params = settings(&probe, spread_p99, exposure_p0_5, &defaults);
    Keyer::new(key, params)?;
    Ok(Calibration {
        key,
        params,
        usable_pixels: usable.len(),
        total_pixels: total,
        spread_median: quantile(&spread, 0.5),
        spread_p99,
        exposure_p0_5,
    })
}
