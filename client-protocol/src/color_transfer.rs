//! Colour-transfer knobs: how strongly the server pulls the rendered pixels toward the camera
//! frame's colour statistics (Reinhard's l-alpha-beta transfer), how many pixels it samples for
//! those statistics, and how it smooths them over time.
//!
//! A scene sets a [`ColorTransferSettings`] for everybody; a user overrides some of it with
//! `set_color_transfer` ([`ColorTransferUpdate`]: only the fields given change) and the server
//! answers with the settings now in force. The ranges live here so that the scene file, the
//! control message and the server agree on what is valid.

use serde::{Deserialize, Serialize};

use crate::error::{ErrorCode, ProtocolError};

/// Default variance blend k: the variance moves 40 % of the way, the seed paper's figure.
pub const DEFAULT_VARIANCE_BLEND: f32 = 0.4;
/// Default mean blend m: the mean moves all the way.
pub const DEFAULT_MEAN_BLEND: f32 = 1.0;
/// Default least pixels a reference region must have (samples times stride squared): about a
/// 32x32 patch, below which a region's statistics are one object's, not the room's light.
pub const DEFAULT_MIN_REFERENCE_PIXELS: u32 = 1024;
/// Default least fraction of the phantoms' pixels (outside people) that must be real for the
/// phantoms to count as seen: less, and what covers them is a passer-by, not the surface.
pub const DEFAULT_MIN_REAL_FRACTION: f32 = 0.5;
/// Largest statistics stride: every 64th pixel in x and y still samples a 640x480 frame 70
/// times, and beyond that the statistics of small objects are noise.
pub const MAX_STATS_STRIDE: u32 = 64;

/// Which way the colour moves.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ColorTransferMode {
    /// Rendered pixels move toward the camera frame's statistics (the room's light reaches the
    /// virtual objects).
    #[default]
    RenderToVideo,
    /// The camera frame's real pixels move toward the render's statistics (a virtual sunset
    /// darkens the room). Chosen per scene only.
    VideoToRender,
}

/// Which of the video's pixels stand for the room's light: the reference statistics the render
/// moves toward (in [`ColorTransferMode::RenderToVideo`]). People are never part of it: a
/// pixel on a person's imposter silhouette is left out, so what visitors wear does not light
/// the virtual objects.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReferenceRegion {
    /// In a scene with phantoms (real surfaces: a table, the floor), the real pixels those
    /// phantoms cover; in one without, every real pixel.
    #[default]
    Auto,
    /// Every real pixel, phantoms or not.
    Room,
}

/// What the render moves toward when the region has too few pixels (a frame of bare cloth, a
/// phantom out of view or hidden by a passer-by).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReferenceFallback {
    /// The render's own statistics: it keeps the colour the scene's lights give it.
    #[default]
    Render,
    /// The room's light as this linear colour: the render's mean moves to it, with the
    /// render's own contrast. JSON `{"color": [r, g, b]}`, each in [0, 1].
    Color([f32; 3]),
}

/// Where a frame's reference statistics came from, as its report says.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReferenceKind {
    /// The real pixels of the scene's phantoms.
    Surfaces,
    /// Every real pixel outside people.
    Room,
    /// [`ReferenceSettings::fallback`]: the region had too few pixels.
    Fallback,
    /// The render's statistics ([`ColorTransferMode::VideoToRender`]).
    Render,
}

impl ReferenceKind {
    pub const ALL: [ReferenceKind; 4] = [Self::Surfaces, Self::Room, Self::Fallback, Self::Render];

    /// The code a rendered frame's header carries (`reference` in [`crate::STAGES`]); 0 is a
    /// frame without a colour transfer.
    pub fn code(self) -> u32 {
        self as u32 + 1
    }

    pub fn from_code(code: u32) -> Option<Self> {
        Self::ALL
            .get(usize::try_from(code.checked_sub(1)?).ok()?)
            .copied()
    }
}

/// The reference a frame's transfer used, and how many of the frame's pixels it stood for
/// (samples times stride squared).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ReferenceUsed {
    pub kind: ReferenceKind,
    pub pixels: u64,
}

/// The reference region's settings: a scene's alone.
///
/// JSON: `{"region":"auto","min_pixels":1024,"min_real_fraction":0.5,"fallback":"render"}`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReferenceSettings {
    pub region: ReferenceRegion,
    /// Fewer pixels than this in the region and the fallback stands in, 1..=2^24.
    pub min_pixels: u32,
    /// With phantoms: the least fraction, in [0, 1], of the phantoms' pixels outside people
    /// that must be real.
    pub min_real_fraction: f32,
    pub fallback: ReferenceFallback,
}

impl Default for ReferenceSettings {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// Largest `min_pixels`: past 2^24 an f32 on the GPU no longer counts exactly.
pub const MAX_MIN_REFERENCE_PIXELS: u32 = 1 << 24;

impl ReferenceSettings {
    /// The defaults, as a constant.
    pub const DEFAULT: ReferenceSettings = ReferenceSettings {
        region: ReferenceRegion::Auto,
        min_pixels: DEFAULT_MIN_REFERENCE_PIXELS,
        min_real_fraction: DEFAULT_MIN_REAL_FRACTION,
        fallback: ReferenceFallback::Render,
    };

    /// Checks every range.
    ///
    /// # Errors
    /// `bad_message` naming the field and the value.
    pub fn validate(&self) -> Result<(), ProtocolError> {
        if !(1..=MAX_MIN_REFERENCE_PIXELS).contains(&self.min_pixels) {
            return Err(bad(format!(
                "color transfer reference min_pixels must be in 1..={MAX_MIN_REFERENCE_PIXELS}, got {}",
                self.min_pixels
            )));
        }
        check_blend("reference min_real_fraction", self.min_real_fraction)?;
        if let ReferenceFallback::Color(rgb) = self.fallback {
            for c in rgb {
                check_blend("reference fallback color", c)?;
            }
        }
        Ok(())
    }
}

/// The colour-transfer settings in force for a user: the scene's, with the user's overrides.
///
/// JSON: `{"enabled":true,"variance_blend":0.4,"mean_blend":1.0,"stride":1,
/// "smoothing_half_life_s":1.0,"mode":"render_to_video","reference":{...},"per_object":false}`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ColorTransferSettings {
    /// Whether frames get the transfer at all.
    pub enabled: bool,
    /// k in [0, 1]: target variance = var_r + k (var_v - var_r).
    pub variance_blend: f32,
    /// m in [0, 1]: target mean = mu_r + m (mu_v - mu_r).
    pub mean_blend: f32,
    /// Statistics use every `stride`-th pixel in x and y, 1..=[`MAX_STATS_STRIDE`].
    pub stride: u32,
    /// Half-life in seconds of the exponential smoothing of the statistics the transfer pulls
    /// toward; 0 turns smoothing off.
    pub smoothing_half_life_s: f32,
    pub mode: ColorTransferMode,
    /// Which pixels stand for the room's light; the scene's alone.
    #[serde(default)]
    pub reference: ReferenceSettings,
    /// Each virtual object matched on its own (render to video): every object moves by the
    /// light's shift (the reference's mean minus the whole render's), and each object's own
    /// spread is matched to the reference's, so objects of different albedo keep their
    /// contrast. Off: the whole render is one population.
    #[serde(default)]
    pub per_object: bool,
}

/// Default smoothing half-life: the reference follows the room's light over seconds, not
/// frames, so a visitor crossing a phantom or a flickering exposure does not pump the render.
pub const DEFAULT_SMOOTHING_HALF_LIFE_S: f32 = 1.0;

impl Default for ColorTransferSettings {
    fn default() -> Self {
        Self {
            enabled: true,
            variance_blend: DEFAULT_VARIANCE_BLEND,
            mean_blend: DEFAULT_MEAN_BLEND,
            stride: 1,
            smoothing_half_life_s: DEFAULT_SMOOTHING_HALF_LIFE_S,
            mode: ColorTransferMode::RenderToVideo,
            reference: ReferenceSettings::default(),
            per_object: false,
        }
    }
}

impl ColorTransferSettings {
    /// Checks every range.
    ///
    /// # Errors
    /// `bad_message` naming the field and the value.
    pub fn validate(&self) -> Result<(), ProtocolError> {
        check_blend("variance_blend", self.variance_blend)?;
        check_blend("mean_blend", self.mean_blend)?;
        check_stride(self.stride)?;
        check_half_life(self.smoothing_half_life_s)?;
        self.reference.validate()
    }

    /// These settings with the fields `update` gives replaced.
    pub fn with(self, update: &ColorTransferUpdate) -> Self {
        Self {
            enabled: update.enabled.unwrap_or(self.enabled),
            variance_blend: update.variance_blend.unwrap_or(self.variance_blend),
            mean_blend: update.mean_blend.unwrap_or(self.mean_blend),
            stride: update.stride.unwrap_or(self.stride),
            smoothing_half_life_s: update
                .smoothing_half_life_s
                .unwrap_or(self.smoothing_half_life_s),
            mode: self.mode,
            reference: self.reference,
            per_object: update.per_object.unwrap_or(self.per_object),
        }
    }
}

/// The `set_color_transfer` message's fields: each one given replaces the user's current value
/// (which starts as the scene's); the others stay. The mode is the scene's alone.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ColorTransferUpdate {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub enabled: Option<bool>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub variance_blend: Option<f32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mean_blend: Option<f32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stride: Option<u32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub smoothing_half_life_s: Option<f32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub per_object: Option<bool>,
}

impl ColorTransferUpdate {
    /// Checks the ranges of the fields given.
    ///
    /// # Errors
    /// `bad_message` naming the field and the value.
    pub fn validate(&self) -> Result<(), ProtocolError> {
        if let Some(k) = self.variance_blend {
            check_blend("variance_blend", k)?;
        }
        if let Some(m) = self.mean_blend {
            check_blend("mean_blend", m)?;
        }
        if let Some(stride) = self.stride {
            check_stride(stride)?;
        }
        if let Some(half_life) = self.smoothing_half_life_s {
            check_half_life(half_life)?;
        }
        Ok(())
    }
}

fn bad(message: String) -> ProtocolError {
    ProtocolError::new(ErrorCode::BadMessage, message)
}

fn check_blend(field: &str, value: f32) -> Result<(), ProtocolError> {
    // `contains` is false for NaN, so a NaN from a binary source is refused too.
    if (0.0..=1.0).contains(&value) {
        Ok(())
    } else {
        Err(bad(format!(
            "color transfer {field} must be in [0, 1], got {value}"
        )))
    }
}

fn check_stride(stride: u32) -> Result<(), ProtocolError> {
    if (1..=MAX_STATS_STRIDE).contains(&stride) {
        Ok(())
    } else {
        Err(bad(format!(
            "color transfer stride must be in 1..={MAX_STATS_STRIDE}, got {stride}"
        )))
    }
}

fn check_half_life(seconds: f32) -> Result<(), ProtocolError> {
    if seconds.is_finite() && seconds >= 0.0 {
        Ok(())
    } else {
        Err(bad(format!(
            "color transfer smoothing_half_life_s must be a finite number >= 0, got {seconds}"
        )))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_papers() {
        let d = ColorTransferSettings::default();
        assert!(d.enabled);
        assert_eq!((d.variance_blend, d.mean_blend, d.stride), (0.4, 1.0, 1));
        assert_eq!(d.smoothing_half_life_s, 1.0);
        assert_eq!(d.reference, ReferenceSettings::default());
        assert_eq!(d.mode, ColorTransferMode::RenderToVideo);
        assert!(d.validate().is_ok());
    }

    #[test]
    fn ranges_are_checked_with_the_field_named() {
        let refused = |update: ColorTransferUpdate, field: &str| {
            let err = update.validate().expect_err("out of range");
            assert_eq!(err.code(), ErrorCode::BadMessage);
            assert!(err.message().contains(field), "{}", err.message());
        };
        for k in [-0.01, 1.01, f32::NAN, f32::INFINITY] {
            refused(
                ColorTransferUpdate {
                    variance_blend: Some(k),
                    ..Default::default()
                },
                "variance_blend",
            );
            refused(
                ColorTransferUpdate {
                    mean_blend: Some(k),
                    ..Default::default()
                },
                "mean_blend",
            );
        }
        for stride in [0, 65, u32::MAX] {
            refused(
                ColorTransferUpdate {
                    stride: Some(stride),
                    ..Default::default()
                },
                "stride",
            );
        }
        for h in [-1.0, f32::NAN, f32::INFINITY] {
            refused(
                ColorTransferUpdate {
                    smoothing_half_life_s: Some(h),
                    ..Default::default()
                },
                "smoothing_half_life_s",
            );
        }
        let edges = ColorTransferUpdate {
            enabled: Some(false),
            variance_blend: Some(0.0),
            mean_blend: Some(1.0),
            stride: Some(64),
            smoothing_half_life_s: Some(0.0),
            per_object: Some(true),
        };
        assert!(edges.validate().is_ok());
    }

    #[test]
    fn reference_settings_are_checked_and_read_as_documented() {
        let json =
            r#"{"region":"auto","min_pixels":1024,"min_real_fraction":0.5,"fallback":"render"}"#;
        let parsed: ReferenceSettings = serde_json::from_str(json).expect("documented shape");
        assert_eq!(parsed, ReferenceSettings::default());
        assert_eq!(serde_json::to_string(&parsed).expect("json"), json);
        let colour: ReferenceSettings =
            serde_json::from_str(r#"{"region":"room","fallback":{"color":[0.2,0.3,0.4]}}"#)
                .expect("colour fallback");
        assert_eq!(colour.region, ReferenceRegion::Room);
        assert_eq!(colour.fallback, ReferenceFallback::Color([0.2, 0.3, 0.4]));
        assert_eq!(colour.min_pixels, DEFAULT_MIN_REFERENCE_PIXELS);
        assert!(serde_json::from_str::<ReferenceSettings>(r#"{"regoin":"room"}"#).is_err());
        for (bad, field) in [
            (
                ReferenceSettings {
                    min_pixels: 0,
                    ..Default::default()
                },
                "min_pixels",
            ),
            (
                ReferenceSettings {
                    min_pixels: MAX_MIN_REFERENCE_PIXELS + 1,
                    ..Default::default()
                },
                "min_pixels",
            ),
            (
                ReferenceSettings {
                    min_real_fraction: f32::NAN,
                    ..Default::default()
                },
                "min_real_fraction",
            ),
            (
                ReferenceSettings {
                    fallback: ReferenceFallback::Color([0.5, 1.5, 0.5]),
                    ..Default::default()
                },
                "fallback color",
            ),
        ] {
            let err = bad.validate().expect_err("out of range");
            assert!(err.message().contains(field), "{}", err.message());
        }
        for kind in ReferenceKind::ALL {
            assert_eq!(ReferenceKind::from_code(kind.code()), Some(kind));
        }
        assert_eq!(ReferenceKind::from_code(0), None);
        assert_eq!(ReferenceKind::from_code(5), None);
    }

    #[test]
    fn updates_replace_only_the_fields_given() {
        let scene = ColorTransferSettings {
            mode: ColorTransferMode::VideoToRender,
            ..Default::default()
        };
        let first = scene.with(&ColorTransferUpdate {
            variance_blend: Some(0.2),
            ..Default::default()
        });
        let second = first.with(&ColorTransferUpdate {
            stride: Some(4),
            smoothing_half_life_s: Some(0.5),
            ..Default::default()
        });
        assert_eq!(
            second,
            ColorTransferSettings {
                variance_blend: 0.2,
                stride: 4,
                smoothing_half_life_s: 0.5,
                ..scene
            }
        );
        assert_eq!(scene.with(&ColorTransferUpdate::default()), scene);
    }

    #[test]
    fn json_shapes() {
        let update: ColorTransferUpdate =
            serde_json::from_str(r#"{"stride":2}"#).expect("partial update");
        assert_eq!(update.stride, Some(2));
        assert!(
            serde_json::from_str::<ColorTransferUpdate>(r#"{"mode":"video_to_render"}"#).is_err()
        );
        assert!(serde_json::from_str::<ColorTransferUpdate>(r#"{"strid":2}"#).is_err());
        assert_eq!(
            serde_json::to_string(&ColorTransferUpdate {
                mean_blend: Some(0.5),
                ..Default::default()
            })
            .expect("json"),
            r#"{"mean_blend":0.5}"#
        );
    }
}
