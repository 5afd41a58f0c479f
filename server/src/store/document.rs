//! A session's shared state as the store keeps it: one JSON document,
//! `{"scene": ..., "lights": [...], "phantoms": [...], "show": ..., "vehicle": ...}`, in a
//! canonical form.
//! Fields come in their declared order, numbers in their shortest round-trip form and never as
//! negative zero, so equal states are equal bytes. A field at its default is left out: the
//! documents of schema version 1, lights alone, read as they were written.

use mrdome_model::outline::PlanePose;
use mrdome_model::scene::{BoxSpec, PhantomSpec, PolygonSpec, QuadSpec};
use mrdome_protocol::LightSpec;
use serde::{Deserialize, Serialize};

/// What a session's operator has made of its world, and what a restart restores.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SharedState {
    /// The scene, by its name among the session's scenes (`None`: the session's first).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scene: Option<String>,
    /// The operator's lights in the order they are drawn: every controllable light but users'
    /// flashlights, which come and go with their users.
    pub lights: Vec<LightSpec>,
    /// The phantoms, once an operator has edited them (`None`: the scene's own).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub phantoms: Option<Vec<PhantomSpec>>,
    /// Whether the show is running or stopped (`running` is left out).
    #[serde(default, skip_serializing_if = "Show::is_running")]
    pub show: Show,
    /// Where the vehicle is (left out at its start).
    #[serde(default, skip_serializing_if = "Vehicle::is_at_start")]
    pub vehicle: Vehicle,
}

/// Where a session's vehicle (the room, with everyone in it) has travelled in the virtual
/// world: the surround's sphere stays put there as it moves.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Vehicle {
    /// World metres from its start, each within [`Vehicle::MAX_TRAVEL_M`].
    pub position: [f32; 3],
}

impl Vehicle {
    /// How far the vehicle may travel along each axis, metres: as far as a surround's centre
    /// may be.
    pub const MAX_TRAVEL_M: f32 = 1e5;

    pub fn is_at_start(&self) -> bool {
        *self == Self::default()
    }

    /// Why the vehicle cannot be where it says, in words.
    ///
    /// # Errors
    /// A coordinate not finite, or farther than [`Vehicle::MAX_TRAVEL_M`].
    pub fn validate(&self) -> Result<(), String> {
        match self
            .position
            .iter()
            .find(|c| !(c.is_finite() && c.abs() <= Self::MAX_TRAVEL_M))
        {
            Some(c) => Err(format!(
                "the vehicle's position {c} is not a finite number of metres within {}",
                Self::MAX_TRAVEL_M
            )),
            None => Ok(()),
        }
    }
}

/// Whether a session's show is on: stopped, each user's camera frames come back as they came,
/// with nothing virtual in them.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Show {
    #[default]
    Running,
    Stopped,
}

impl Show {
    pub fn is_running(&self) -> bool {
        *self == Self::Running
    }
}

impl SharedState {
    /// The canonical JSON document.
    ///
    /// # Errors
    /// Only if serde_json fails to write plain structs, which it does not.
    pub fn to_json(&self) -> Result<String, serde_json::Error> {
        let canonical = Self {
            scene: self.scene.clone(),
            lights: self.lights.iter().map(canonical).collect(),
            phantoms: self
                .phantoms
                .as_ref()
                .map(|p| p.iter().map(canonical_phantom).collect()),
            show: self.show,
            vehicle: Vehicle {
                position: self.vehicle.position.map(|v| v + 0.0),
            },
        };
        serde_json::to_string(&canonical)
    }

    /// The state a document describes, every light checked as `set_light` checks it.
    ///
    /// # Errors
    /// What is wrong: not JSON of this shape, an invalid light, two lights with one id, a
    /// vehicle out of bounds.
    pub fn from_json(text: &str) -> Result<Self, String> {
        let state: Self = serde_json::from_str(text).map_err(|err| err.to_string())?;
        state.vehicle.validate()?;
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

/// `phantom` with every negative zero made positive.
fn canonical_phantom(phantom: &PhantomSpec) -> PhantomSpec {
    let n = |v: f32| v + 0.0;
    let d = |v: f64| v + 0.0;
    PhantomSpec {
        id: phantom.id.clone(),
        kind: phantom.kind,
        quad: phantom.quad.as_ref().map(|quad| QuadSpec {
            center: quad.center.map(n),
            size: quad.size.map(n),
            subdivisions: quad.subdivisions,
        }),
        polygon: phantom.polygon.as_ref().map(|polygon| PolygonSpec {
            pose: PlanePose {
                position: polygon.pose.position.map(d),
                orientation: polygon.pose.orientation.map(d),
            },
            points: polygon.points.iter().map(|p| p.map(d)).collect(),
        }),
        cuboid: phantom.cuboid.as_ref().map(|cuboid| BoxSpec {
            center: cuboid.center.map(n),
            size: cuboid.size.map(n),
            yaw_degrees: cuboid.yaw_degrees.map(n),
        }),
        albedo: phantom.albedo.map(|a| a.map(n)),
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
