//! Chroma-key knobs: the key colour a user's cloth takes in their camera and how tightly the
//! server keys it. The hello names the key colour; `set_key` ([`KeyUpdate`]) changes the colour
//! or the settings later, `calibrate_key` asks the server to estimate both from the user's next
//! camera frame (bare cloth), and the server answers either with a `key` message
//! ([`KeySettings`]: what is now in force).
//!
//! The ranges are checked here; whether a colour can be keyed at all (a grey, black or white
//! key has no chroma to key on) is the server's judgement and is refused there with
//! `bad_handshake` in a hello or `bad_message` in `set_key`.

use serde::{Deserialize, Serialize};

use crate::error::{ErrorCode, ProtocolError};
use crate::key_color::KeyColor;

/// Smallest softness accepted: a zero-width ramp would make the matte a hard threshold that
/// flickers along every edge.
pub const MIN_KEY_SOFTNESS: f32 = 0.005;

/// The key in force for a user.
///
/// JSON: `{"key_color":"#00ff40","similarity":0.22,"softness":0.12,"despill":1.0,
/// "calibrated":false,"model":{"phase":"tracking","frames":42,"dark":0.48,"light_min":0.7,
/// "light_max":1.2}}`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KeySettings {
    pub key_color: KeyColor,
    /// Chroma distance from the key up to which a pixel is fully key, in [0, 1].
    pub similarity: f32,
    /// Width of the ramp above `similarity` over which the matte rises to 1, in
    /// [[`MIN_KEY_SOFTNESS`], 1].
    pub softness: f32,
    /// Spill suppression on real pixels near the key, 0 (off) to 1.
    pub despill: f32,
    /// True when these came from `calibrate_key`.
    pub calibrated: bool,
    /// What the server has learned of the user's cloth from their frames; absent where the
    /// scene does not learn it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<KeyModel>,
}

/// The server's model of a user's cloth, learned from their frames (`mrdome_model::chroma_key::
/// online`): where it stands, and what it has made of the cloth.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KeyModel {
    pub phase: KeyModelPhase,
    /// Frames the model has learned from since the hello, `set_key` or `calibrate_key` (which
    /// start it afresh; calibration counts as a warm-up).
    pub frames: u64,
    /// The dark guard in force: cloth darker than 70 % of this, relative to the cloth's local
    /// light, is taken for something dark in front of it.
    pub dark: f32,
    /// The cloth's light across the frame relative to the key colour's, in its dimmest and
    /// brightest part (both 1 before the model has measured it).
    pub light_min: f32,
    pub light_max: f32,
}

/// Where a user's cloth model stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum KeyModelPhase {
    /// No frame has shown enough bare cloth yet: the key colour and settings as given.
    Seeded,
    /// Learning from its first frames.
    WarmingUp,
    /// Following the cloth slowly as the light changes.
    Tracking,
}

/// The `set_key` message's fields: each one given replaces the user's current value.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KeyUpdate {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub key_color: Option<KeyColor>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub similarity: Option<f32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub softness: Option<f32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub despill: Option<f32>,
}

impl KeyUpdate {
    /// Checks the ranges of the fields given.
    ///
    /// # Errors
    /// `bad_message` naming the field and the value.
    pub fn validate(&self) -> Result<(), ProtocolError> {
        if let Some(s) = self.similarity {
            check("similarity", s, 0.0)?;
        }
        if let Some(s) = self.softness {
            check("softness", s, MIN_KEY_SOFTNESS)?;
        }
        if let Some(d) = self.despill {
            check("despill", d, 0.0)?;
        }
        Ok(())
    }
}

fn check(field: &str, value: f32, min: f32) -> Result<(), ProtocolError> {
    // `contains` is false for NaN.
    if (min..=1.0).contains(&value) {
        Ok(())
    } else {
        Err(ProtocolError::new(
            ErrorCode::BadMessage,
            format!("{field} must be in [{min}, 1], got {value}"),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_key_message_without_a_model_reads_as_one_with_none() {
        let old = r##"{"key_color":"#00ff40","similarity":0.22,"softness":0.12,"despill":1.0,"calibrated":false}"##;
        let key: KeySettings = serde_json::from_str(old).expect("a key without its model");
        assert_eq!(key.model, None);
        assert_eq!(serde_json::to_string(&key).expect("json"), old);
    }

    #[test]
    fn ranges_are_checked_field_by_field() {
        assert!(KeyUpdate::default().validate().is_ok());
        let ok = KeyUpdate {
            key_color: Some(KeyColor::new(0, 255, 64)),
            similarity: Some(0.0),
            softness: Some(1.0),
            despill: Some(0.5),
        };
        assert!(ok.validate().is_ok());
        for bad in [
            KeyUpdate {
                similarity: Some(1.5),
                ..KeyUpdate::default()
            },
            KeyUpdate {
                softness: Some(0.0),
                ..KeyUpdate::default()
            },
            KeyUpdate {
                despill: Some(f32::NAN),
                ..KeyUpdate::default()
            },
        ] {
            let err = bad.validate().expect_err("out of range");
            assert_eq!(err.code(), ErrorCode::BadMessage);
        }
    }
}
