//! The keyer's settings and their validation: [`KeyParams`] (what a user or the server tunes),
//! [`Keyer`] (a key colour checked against those settings, with the constants every pixel needs
//! worked out once) and [`KeyError`], whose messages are written to be shown to a client.
//!
//! A key colour is refused when it has too little chroma to be told apart from grey (black,
//! white and greys: normalised chroma under [`MIN_KEY_CHROMA`]), when it is so dark that its
//! chroma is mostly noise (brightest channel under [`MIN_KEY_VALUE`]), and when the similarity
//! and softness reach grey (every grey pixel would then be keyed). Every number is checked to be finite and in
//! range, so nothing downstream can divide by zero or produce NaN.

use mrdome_protocol::KeyColor;
use serde::Serialize;

use super::matte;

/// Key colours whose normalised chroma ([`matte::normalised_chroma`]) is below this are refused
/// as having no chroma: the spread of the channels (max - min) must be at least about 15 % of
/// the brightest. #808080 has 0, #a0b0a0 has 0.08 (refused), #60a060 has 0.37 (accepted).
pub const MIN_KEY_CHROMA: f64 = 0.15;

/// Key colours whose brightest channel (encoded sRGB) is below this are refused as too dark:
/// their chroma is mostly noise.
pub const MIN_KEY_VALUE: f64 = 0.15;

/// The narrowest ramp from key to real. A hard step would flip pixels on and off with sensor
/// noise, and would make the GPU's f32 and the reference's f64 disagree by a whole level on
/// pixels at the threshold.
pub const MIN_SOFTNESS: f64 = 0.005;

/// How the matte is computed from a frame; everything but the key colour.
///
/// Distances are in the normalised chroma plane of [`matte`] (0 = the key's
/// chroma exactly, about 0.9 from a saturated key to grey); levels are sRGB-encoded values in
/// [0, 1].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct KeyParams {
    /// Chroma distance from the key up to which a pixel is fully key (alpha 0).
    pub similarity: f64,
    /// Width of the ramp above `similarity` over which alpha rises linearly to 1.
    pub softness: f64,
    /// Strength of spill suppression, 0 (off) to 1 (the key-coloured cast removed entirely).
    pub despill: f64,
    /// The darkest the cloth gets, as a fraction of the light of the key colour (linear light
    /// of the brightest channel). Pixels with less than 70 % of that are real (alpha 1): they
    /// are darker than any cloth, so something dark stands there; chroma is trusted fully
    /// from `dark` up.
    pub dark: f64,
    /// Pixels whose smallest channel (encoded sRGB) is at or above this are real; chroma is
    /// trusted fully from `bright - GUARD_RAMP` down.
    pub bright: f64,
    /// Remove isolated specks from the thresholded matte (see [`matte::clean_specks`]). Off
    /// by default: on the generated set it changes the mean IoU by less than 1e-5 either way
    /// (`BENCHMARKS.md`), so the second dispatch is not worth its time; noisier cameras than
    /// the generated ones may want it.
    pub clean_specks: bool,
}

impl Default for KeyParams {
    /// The server's defaults, also the CLI's. Chosen on the generated set and checked on the
    /// real green-screen frame (see `BENCHMARKS.md`, "Chroma key").
    fn default() -> Self {
        Self {
            similarity: 0.22,
            softness: 0.12,
            despill: 1.0,
            dark: 0.5,
            bright: 0.92,
            clean_specks: false,
        }
    }
}

/// Why a key colour, its settings or a calibration frame cannot be used. The messages are
/// meant for the person who chose them.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum KeyError {
    #[error(
        "key colour {color} has almost no chroma ({chroma:.3}; at least {MIN_KEY_CHROMA} is needed): black, white and greys cannot be keyed, choose the colour your cloth shows under your headset light"
    )]
    NoChroma { color: KeyColor, chroma: f64 },
    #[error(
        "key colour {color} is too dark to key (brightest channel {value:.3}; at least {minimum:.3} is needed): pixels that dark are treated as real"
    )]
    TooDark {
        color: KeyColor,
        value: f64,
        minimum: f64,
    },
    #[error(
        "similarity {similarity} plus softness {softness} reaches grey for key colour {color} (its chroma is {chroma:.3}): every grey pixel would be keyed; lower them"
    )]
    ReachesGrey {
        color: KeyColor,
        similarity: f64,
        softness: f64,
        chroma: f64,
    },
    #[error("{name} must be a number in [{min}, {max}], got {value}")]
    OutOfRange {
        name: &'static str,
        value: f64,
        min: f64,
        max: f64,
    },
    #[error("a {width}x{height} RGBA8 frame has {expected} bytes, got {actual}")]
    FrameLength {
        width: u32,
        height: u32,
        expected: usize,
        actual: usize,
    },
    #[error("frame size {width}x{height} is empty")]
    EmptyFrame { width: u32, height: u32 },
    #[error(
        "the calibration frame has too few usable cloth pixels ({usable} of {total}; at least {needed} are needed): show the camera the bare cloth, lit by your headset light"
    )]
    TooFewCalibrationPixels {
        usable: usize,
        total: usize,
        needed: usize,
    },
}

fn check_range(name: &'static str, value: f64, min: f64, max: f64) -> Result<(), KeyError> {
    if value.is_finite() && (min..=max).contains(&value) {
        Ok(())
    } else {
        Err(KeyError::OutOfRange {
            name,
            value,
            min,
            max,
        })
    }
}

impl KeyParams {
    /// Checks that every setting is finite and in range.
    ///
    /// # Errors
    /// [`KeyError::OutOfRange`] naming the first setting that is not.
    pub fn validate(&self) -> Result<(), KeyError> {
        check_range("similarity", self.similarity, 0.0, 1.0)?;
        check_range("softness", self.softness, MIN_SOFTNESS, 1.0)?;
        check_range("despill", self.despill, 0.0, 1.0)?;
        check_range("dark", self.dark, 0.05, 1.0)?;
        check_range("bright", self.bright, 0.5, 1.0)?;
        Ok(())
    }
}

/// A key colour validated against its [`KeyParams`], with the per-frame constants derived.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Keyer {
    color: KeyColor,
    params: KeyParams,
    /// The key's normalised chroma.
    key_chroma: [f64; 2],
    /// Unit vector along `key_chroma`: the direction of the key's hue in the chroma plane.
    hue: [f64; 2],
    /// The key's brightest channel plus the sRGB offset: exposures are measured against it.
    key_level: f64,
    /// The cloth's light across frames of one size, where it is known.
    levels: Option<matte::ClothLevels>,
}

impl Keyer {
    /// # Errors
    /// [`KeyError::OutOfRange`] for a bad setting; [`KeyError::NoChroma`], [`KeyError::TooDark`]
    /// or [`KeyError::ReachesGrey`] for a key colour that cannot be keyed with them.
    pub fn new(color: KeyColor, params: KeyParams) -> Result<Self, KeyError> {
        params.validate()?;
        let rgb = color.0.map(|c| f64::from(c) / 255.0);
        let key_chroma = matte::normalised_chroma(rgb);
        let chroma = key_chroma[0].hypot(key_chroma[1]);
        // 8-bit inputs: the chroma is always finite.
        if chroma < MIN_KEY_CHROMA {
            return Err(KeyError::NoChroma { color, chroma });
        }
        let value = rgb[0].max(rgb[1]).max(rgb[2]);
        let minimum = MIN_KEY_VALUE;
        if value < minimum {
            return Err(KeyError::TooDark {
                color,
                value,
                minimum,
            });
        }
        if params.similarity + params.softness >= chroma {
            return Err(KeyError::ReachesGrey {
                color,
                similarity: params.similarity,
                softness: params.softness,
                chroma,
            });
        }
        Ok(Self {
            color,
            params,
            key_chroma,
            hue: [key_chroma[0] / chroma, key_chroma[1] / chroma],
            key_level: value + matte::SRGB_OFFSET,
            levels: None,
        })
    }

    /// This keyer measuring the dark guard against `levels`, the cloth's light across frames
    /// of their size (`None`: against the key's light everywhere).
    pub fn with_levels(mut self, levels: Option<matte::ClothLevels>) -> Self {
        self.levels = levels;
        self
    }

    /// The levels this keyer carries, for frames of whichever size they fit.
    pub fn levels(&self) -> Option<&matte::ClothLevels> {
        self.levels.as_ref()
    }

    /// The levels this keyer carries, when they are those of `width` x `height` frames.
    pub fn levels_for(&self, width: u32, height: u32) -> Option<&matte::ClothLevels> {
        self.levels.as_ref().filter(|l| l.fits(width, height))
    }

    pub fn color(&self) -> KeyColor {
        self.color
    }

    pub fn params(&self) -> &KeyParams {
        &self.params
    }

    /// The key's normalised chroma (see [`matte::normalised_chroma`]).
    pub fn key_chroma(&self) -> [f64; 2] {
        self.key_chroma
    }

    /// Unit vector of the key's hue in the chroma plane (spill is removed along it).
    pub fn hue(&self) -> [f64; 2] {
        self.hue
    }

    /// `max(R, G, B) + 0.055` of the key colour (encoded sRGB): a pixel's exposure relative to
    /// the key is `((max(R, G, B) + 0.055) / key_level)^2.4`, the ratio of their linear light.
    pub fn key_level(&self) -> f64 {
        self.key_level
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colours_without_chroma_are_refused_with_a_message_a_person_can_act_on() {
        for grey in [
            KeyColor::new(0, 0, 0),
            KeyColor::new(255, 255, 255),
            KeyColor::new(128, 128, 128),
            KeyColor::new(0xa0, 0xb0, 0xa0),
        ] {
            let err = Keyer::new(grey, KeyParams::default()).expect_err("grey must be refused");
            assert!(matches!(err, KeyError::NoChroma { .. }), "{grey}: {err:?}");
            let text = err.to_string();
            assert!(text.contains(&grey.to_string()), "{text}");
            assert!(text.contains("cannot be keyed"), "{text}");
        }
        assert!(Keyer::new(KeyColor::new(0x60, 0xa0, 0x60), KeyParams::default()).is_ok());
    }

    #[test]
    fn dark_keys_and_settings_that_reach_grey_are_refused() {
        let dark = Keyer::new(KeyColor::new(0, 20, 0), KeyParams::default());
        assert!(matches!(dark, Err(KeyError::TooDark { .. })), "{dark:?}");
        let wide = KeyParams {
            similarity: 0.6,
            softness: 0.3,
            ..KeyParams::default()
        };
        let grey = Keyer::new(KeyColor::new(40, 190, 70), wide);
        assert!(
            matches!(grey, Err(KeyError::ReachesGrey { .. })),
            "{grey:?}"
        );
    }

    #[test]
    fn out_of_range_and_non_finite_settings_are_refused() {
        let base = KeyParams::default();
        for params in [
            KeyParams {
                similarity: f64::NAN,
                ..base
            },
            KeyParams {
                softness: 0.0,
                ..base
            },
            KeyParams {
                despill: 1.5,
                ..base
            },
            KeyParams { dark: -0.1, ..base },
            KeyParams {
                bright: f64::INFINITY,
                ..base
            },
        ] {
            assert!(
                matches!(params.validate(), Err(KeyError::OutOfRange { .. })),
                "{params:?}"
            );
        }
        assert!(base.validate().is_ok());
    }
}
