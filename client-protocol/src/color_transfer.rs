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

/// The colour-transfer settings in force for a user: the scene's, with the user's overrides.
///
/// JSON: `{"enabled":true,"variance_blend":0.4,"mean_blend":1.0,"stride":1,
/// "smoothing_half_life_s":0.0,"mode":"render_to_video"}`.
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
}

impl Default for ColorTransferSettings {
    fn default() -> Self {
        Self {
            enabled: true,
            variance_blend: DEFAULT_VARIANCE_BLEND,
            mean_blend: DEFAULT_MEAN_BLEND,
            stride: 1,
            smoothing_half_life_s: 0.0,
            mode: ColorTransferMode::RenderToVideo,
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
        check_half_life(self.smoothing_half_life_s)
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
        assert_eq!(d.smoothing_half_life_s, 0.0);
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
        };
        assert!(edges.validate().is_ok());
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
