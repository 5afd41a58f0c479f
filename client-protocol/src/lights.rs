//! Virtual lights that users control: a scene file's `lights` and the `set_light` and
//! `remove_light` messages take the same [`LightSpec`], and the server answers with `lights`
//! (every controllable light now in force). A light lights virtual objects and, through the
//! phantoms, the real room; with `shadows` the virtual objects cast shadows in it.
//!
//! Units as in the scene file: a directional light's `intensity` is its irradiance at normal
//! incidence, a point or spot light's its radiant intensity (W/sr), falling off with distance
//! squared and, with a `radius`, smoothly to zero at that distance.

use serde::{Deserialize, Serialize};

use crate::error::{ErrorCode, ProtocolError};

/// Longest light id, bytes.
pub const MAX_LIGHT_ID_BYTES: usize = 64;
/// A spot's soft edge unless it says otherwise: the outer fifth of its half-angle fades.
pub const DEFAULT_SPOT_SOFTNESS: f32 = 0.2;

fn default_softness() -> f32 {
    DEFAULT_SPOT_SOFTNESS
}

fn is_false(b: &bool) -> bool {
    !*b
}

/// One light. JSON: `{"id":"lamp","kind":"point","position":[0.0,2.0,0.0],
/// "color":[1.0,0.8,0.6],"intensity":5.0,"radius":6.0,"shadows":true}`; `kind` is
/// `directional` (with `direction`, the way the light travels), `point`, or `spot` (with
/// `direction`, the way it points, `beam_degrees`, the cone's full angle, and `softness`).
/// `"real": true` marks a light the room really has (the default is a virtual light, whose
/// light is added to the real surfaces the phantoms stand for).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum LightSpec {
    Directional {
        id: String,
        direction: [f32; 3],
        color: [f32; 3],
        intensity: f32,
        #[serde(default, skip_serializing_if = "is_false")]
        shadows: bool,
        /// The light is one the room really has (modelled so that virtual objects are lit
        /// like the real ones and shadow the real surfaces); otherwise it is virtual and adds
        /// its light to the real surfaces too.
        #[serde(default, skip_serializing_if = "is_false")]
        real: bool,
    },
    Point {
        id: String,
        position: [f32; 3],
        color: [f32; 3],
        intensity: f32,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        radius: Option<f32>,
        #[serde(default, skip_serializing_if = "is_false")]
        shadows: bool,
        /// The light is one the room really has (modelled so that virtual objects are lit
        /// like the real ones and shadow the real surfaces); otherwise it is virtual and adds
        /// its light to the real surfaces too.
        #[serde(default, skip_serializing_if = "is_false")]
        real: bool,
    },
    Spot {
        id: String,
        position: [f32; 3],
        direction: [f32; 3],
        color: [f32; 3],
        intensity: f32,
        beam_degrees: f32,
        #[serde(default = "default_softness")]
        softness: f32,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        radius: Option<f32>,
        #[serde(default, skip_serializing_if = "is_false")]
        shadows: bool,
        /// The light is one the room really has (modelled so that virtual objects are lit
        /// like the real ones and shadow the real surfaces); otherwise it is virtual and adds
        /// its light to the real surfaces too.
        #[serde(default, skip_serializing_if = "is_false")]
        real: bool,
    },
}

impl LightSpec {
    pub fn id(&self) -> &str {
        match self {
            Self::Directional { id, .. } | Self::Point { id, .. } | Self::Spot { id, .. } => id,
        }
    }

    /// Checks every field: a non-empty id of printable characters, finite numbers, colour
    /// and intensity >= 0, a non-zero direction, radius >= 0, beam 0 to 180 degrees,
    /// softness 0 to 1.
    ///
    /// # Errors
    /// `bad_message` naming the field and the value.
    pub fn validate(&self) -> Result<(), ProtocolError> {
        let id = self.id();
        if id.is_empty() || id.len() > MAX_LIGHT_ID_BYTES || id.chars().any(char::is_control) {
            return Err(bad(format!(
                "light id must be 1 to {MAX_LIGHT_ID_BYTES} bytes without control characters, got {id:?}"
            )));
        }
        let finite = |field: &str, v: &[f32]| {
            if v.iter().all(|x| x.is_finite()) {
                Ok(())
            } else {
                Err(bad(format!(
                    "light {id:?}: {field} must be finite, got {v:?}"
                )))
            }
        };
        let non_negative = |field: &str, v: &[f32]| {
            finite(field, v)?;
            if v.iter().all(|x| *x >= 0.0) {
                Ok(())
            } else {
                Err(bad(format!(
                    "light {id:?}: {field} must be >= 0, got {v:?}"
                )))
            }
        };
        let direction = |v: &[f32; 3]| {
            finite("direction", v)?;
            if v.iter().map(|x| x * x).sum::<f32>() > 1e-12 {
                Ok(())
            } else {
                Err(bad(format!("light {id:?}: direction must not be zero")))
            }
        };
        match self {
            Self::Directional {
                direction: d,
                color,
                intensity,
                ..
            } => {
                direction(d)?;
                non_negative("color", color)?;
                non_negative("intensity", &[*intensity])
            }
            Self::Point {
                position,
                color,
                intensity,
                radius,
                ..
            } => {
                finite("position", position)?;
                non_negative("color", color)?;
                non_negative("intensity", &[*intensity])?;
                non_negative("radius", radius.as_slice())
            }
            Self::Spot {
                position,
                direction: d,
                color,
                intensity,
                beam_degrees,
                softness,
                radius,
                ..
            } => {
                finite("position", position)?;
                direction(d)?;
                non_negative("color", color)?;
                non_negative("intensity", &[*intensity])?;
                non_negative("radius", radius.as_slice())?;
                if !(0.0..=180.0).contains(beam_degrees) {
                    return Err(bad(format!(
                        "light {id:?}: beam_degrees must be 0 to 180, got {beam_degrees}"
                    )));
                }
                if !(0.0..=1.0).contains(softness) {
                    return Err(bad(format!(
                        "light {id:?}: softness must be 0 to 1, got {softness}"
                    )));
                }
                Ok(())
            }
        }
    }
}

/// A user's flashlight: a spot at their camera, pointing where they look, moving with every
/// pose they send. `set_flashlight` takes it; `on: false` turns it off.
///
/// JSON: `{"on":true,"color":[1.0,0.95,0.85],"intensity":6.0,"beam_degrees":30.0,
/// "softness":0.3,"shadows":true}`; every field but `on` optional, defaults as shown.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Flashlight {
    pub on: bool,
    #[serde(default = "Flashlight::default_color")]
    pub color: [f32; 3],
    #[serde(default = "Flashlight::default_intensity")]
    pub intensity: f32,
    #[serde(default = "Flashlight::default_beam")]
    pub beam_degrees: f32,
    #[serde(default = "Flashlight::default_softness")]
    pub softness: f32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub radius: Option<f32>,
    #[serde(default = "Flashlight::default_shadows")]
    pub shadows: bool,
}

impl Flashlight {
    fn default_color() -> [f32; 3] {
        [1.0, 0.95, 0.85]
    }
    fn default_intensity() -> f32 {
        6.0
    }
    fn default_beam() -> f32 {
        30.0
    }
    fn default_softness() -> f32 {
        0.3
    }
    fn default_shadows() -> bool {
        true
    }

    /// The flashlight as a spot named `id` at `position`, pointing along `direction`.
    pub fn spot(&self, id: String, position: [f32; 3], direction: [f32; 3]) -> LightSpec {
        LightSpec::Spot {
            id,
            position,
            direction,
            color: self.color,
            intensity: self.intensity,
            beam_degrees: self.beam_degrees,
            softness: self.softness,
            radius: self.radius,
            shadows: self.shadows,
            real: false,
        }
    }

    /// Checks the fields as a spot's.
    ///
    /// # Errors
    /// `bad_message` naming the field.
    pub fn validate(&self) -> Result<(), ProtocolError> {
        self.spot("flashlight".into(), [0.0; 3], [0.0, 0.0, -1.0])
            .validate()
    }
}

/// What the wand's ray hit: a virtual object of the scene, with the text the scene gives it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Picked {
    /// The mesh's id in the scene file.
    pub id: String,
    pub name: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub info: Option<String>,
    /// Along the ray from the camera, metres.
    pub distance_m: f32,
}

fn bad(message: String) -> ProtocolError {
    ProtocolError::new(ErrorCode::BadMessage, message)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spot() -> LightSpec {
        LightSpec::Spot {
            id: "torch".into(),
            position: [0.0, 1.5, 0.0],
            direction: [0.0, -1.0, 0.0],
            color: [1.0; 3],
            intensity: 4.0,
            beam_degrees: 40.0,
            softness: 0.2,
            radius: None,
            shadows: true,
            real: false,
        }
    }

    #[test]
    fn lights_round_trip_and_a_spot_defaults_its_softness() {
        let text = serde_json::to_string(&spot()).expect("json");
        assert_eq!(
            text,
            r#"{"kind":"spot","id":"torch","position":[0.0,1.5,0.0],"direction":[0.0,-1.0,0.0],"color":[1.0,1.0,1.0],"intensity":4.0,"beam_degrees":40.0,"softness":0.2,"shadows":true}"#
        );
        let short = r#"{"kind":"spot","id":"torch","position":[0,1.5,0],"direction":[0,-1,0],"color":[1,1,1],"intensity":4,"beam_degrees":40,"shadows":true}"#;
        assert_eq!(
            serde_json::from_str::<LightSpec>(short).expect("parse"),
            spot()
        );
        assert!(serde_json::from_str::<LightSpec>(r#"{"kind":"point","id":"a","position":[0,0,0],"color":[1,1,1],"intensity":1,"beam_degrees":3}"#).is_err());
    }

    #[test]
    fn every_bad_field_is_named() {
        assert_eq!(spot().validate(), Ok(()));
        let spot_with =
            |beam: f32, softness: f32, direction: [f32; 3], y: f32, radius: f32, id: &str| {
                LightSpec::Spot {
                    id: id.into(),
                    position: [0.0, y, 0.0],
                    direction,
                    color: [1.0; 3],
                    intensity: 4.0,
                    beam_degrees: beam,
                    softness,
                    radius: Some(radius),
                    shadows: true,
                    real: false,
                }
            };
        let down = [0.0, -1.0, 0.0];
        let cases = [
            (spot_with(181.0, 0.2, down, 1.0, 1.0, "t"), "beam_degrees"),
            (spot_with(40.0, -0.1, down, 1.0, 1.0, "t"), "softness"),
            (spot_with(40.0, 0.2, [0.0; 3], 1.0, 1.0, "t"), "direction"),
            (spot_with(40.0, 0.2, down, f32::NAN, 1.0, "t"), "position"),
            (spot_with(40.0, 0.2, down, 1.0, -1.0, "t"), "radius"),
            (spot_with(40.0, 0.2, down, 1.0, 1.0, ""), "light id"),
        ];
        for (light, field) in cases {
            let err = light.validate().expect_err(field);
            assert!(err.message().contains(field), "{}", err.message());
            assert_eq!(err.code(), ErrorCode::BadMessage);
        }
        // The hard cases are valid lights: beam 0 and 180, radius 0.
        for light in [
            spot_with(0.0, 0.2, down, 1.0, 1.0, "t"),
            spot_with(180.0, 0.2, down, 1.0, 1.0, "t"),
            spot_with(40.0, 0.2, down, 1.0, 0.0, "t"),
        ] {
            assert_eq!(light.validate(), Ok(()));
        }
    }
}
