//! A session's shared state as the store keeps it: one JSON document, `{"lights": [...]}`, in
//! a canonical form. Fields come in their declared order, numbers in their shortest
//! round-trip form and never as negative zero, so equal states are equal bytes.

use mrdome_protocol::LightSpec;
use serde::{Deserialize, Serialize};

/// What a session's operator has made of its world, and what a restart restores.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SharedState {
    /// The operator's lights in the order they are drawn: every controllable light but users'
    /// flashlights, which come and go with their users.
    pub lights: Vec<LightSpec>,
}

impl SharedState {
    /// The canonical JSON document.
    ///
    /// # Errors
    /// Only if serde_json fails to write plain structs, which it does not.
    pub fn to_json(&self) -> Result<String, serde_json::Error> {
        let canonical = Self {
            lights: self.lights.iter().map(canonical).collect(),
        };
        serde_json::to_string(&canonical)
    }

    /// The state a document describes, every light checked as `set_light` checks it.
    ///
    /// # Errors
    /// What is wrong: not JSON of this shape, an invalid light, two lights with one id.
    pub fn from_json(text: &str) -> Result<Self, String> {
        let state: Self = serde_json::from_str(text).map_err(|err| err.to_string())?;
        for light in &state.lights {
            light.validate().map_err(|err| err.to_string())?;
        }
        let mut ids: Vec<&str> = state.lights.iter().map(LightSpec::id).collect();
        ids.sort_unstable();
        if let Some(pair) = ids.windows(2).find(|pair| pair[0] == pair[1]) {
            return Err(format!("two lights have id {:?}", pair[0]));
        }
        Ok(state)
    }
}

/// `light` with every negative zero made positive: equal to it, and written the same as
/// every light equal to it.
fn canonical(light: &LightSpec) -> LightSpec {
    // IEEE 754: -0.0 + 0.0 is +0.0, and x + 0.0 is x for every other x.
    let n = |v: f32| v + 0.0;
    let v = |a: [f32; 3]| a.map(n);
    match light.clone() {
        LightSpec::Directional {
            id,
            direction,
            color,
            intensity,
            shadows,
            real,
        } => LightSpec::Directional {
            id,
            direction: v(direction),
            color: v(color),
            intensity: n(intensity),
            shadows,
            real,
        },
        LightSpec::Point {
            id,
            position,
            color,
            intensity,
            radius,
            shadows,
            real,
        } => LightSpec::Point {
            id,
            position: v(position),
            color: v(color),
            intensity: n(intensity),
            radius: radius.map(n),
            shadows,
            real,
        },
        LightSpec::Spot {
            id,
            position,
            direction,
            color,
            intensity,
            beam_degrees,
            softness,
            radius,
            shadows,
            real,
        } => LightSpec::Spot {
            id,
            position: v(position),
            direction: v(direction),
            color: v(color),
            intensity: n(intensity),
            beam_degrees: n(beam_degrees),
            softness: n(softness),
            radius: radius.map(n),
            shadows,
            real,
        },
    }
}
