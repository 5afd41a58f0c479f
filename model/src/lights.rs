//! Direct lights: what the renderer lights surfaces with besides ambient and SH environment
//! light. A scene's own `light`, and the brightest regions of its environment as median-cut
//! directional lights (`sh::point_basis`), become [`DirectLight`]s; `mrdome_render::lights` uploads them
//! with their shadow maps, and [`DirectLight::irradiance`] is the f64 reference of what
//! `lights.wgsl` computes for an unshadowed point.

use mrdome_protocol::LightSpec;

/// Most direct lights a scene may have (the size of `lights.wgsl`'s array).
pub const MAX_LIGHTS: usize = 16;
/// Most of them that may cast shadows.
pub const MAX_SHADOWED_LIGHTS: usize = 8;
/// Most shadow maps in all (layers of the shadow-map array): a directional light or a spot up
/// to 120 degrees takes one, a point light or a wider spot a cube of six.
pub const MAX_SHADOW_LAYERS: usize = 16;

/// Spots wider than this get a cube of six shadow maps, like a point light.
pub const WIDEST_SPOT_MAP_DEGREES: f64 = 120.0;

/// The shadow maps `light` takes: 0 without shadows, 1 for a directional light or a spot up to
/// 120 degrees, 6 (a cube) for a point light or a wider spot.
pub fn shadow_layers(light: &DirectLight) -> usize {
    match light.emitter {
        _ if !light.shadows => 0,
        Emitter::Directional { .. } => 1,
        Emitter::Spot { beam_degrees, .. } if beam_degrees <= WIDEST_SPOT_MAP_DEGREES => 1,
        Emitter::Spot { .. } | Emitter::Point { .. } => 6,
    }
}
/// Point lights closer than this to a surface light it as if from this distance, so a light on
/// or inside a surface gives a large but finite irradiance.
pub const MIN_LIGHT_DISTANCE_M: f64 = 0.01;

/// Where a light's light comes from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Emitter {
    /// From infinitely far away, in this unit direction (toward the light).
    Directional { toward: [f64; 3] },
    /// From a point, falling off with distance squared, and smoothly to zero at `radius`
    /// (`None`: it reaches everywhere).
    Point {
        position: [f64; 3],
        radius: Option<f64>,
    },
    /// A point light that shines only into a cone: along the unit `direction`, over
    /// `beam_degrees` (the cone's full angle, 0 to 180) whose outer `softness` (0 to 1) of the
    /// half-angle fades smoothly to zero at the edge.
    Spot {
        position: [f64; 3],
        radius: Option<f64>,
        direction: [f64; 3],
        beam_degrees: f64,
        softness: f64,
    },
}

impl Emitter {
    /// The cosines of the cone's outer edge (no light) and inner edge (full light) of a spot.
    pub fn cone_cosines(beam_degrees: f64, softness: f64) -> (f64, f64) {
        let half = (beam_degrees / 2.0).to_radians();
        (half.cos(), (half * (1.0 - softness)).cos())
    }

    /// The fraction of a spot's light that goes along `out` (unit, from the light): 1 inside
    /// the inner cone, 0 outside the outer one, smoothstep between; 1 for other emitters.
    pub fn cone_factor(&self, out: [f64; 3]) -> f64 {
        let Emitter::Spot {
            direction,
            beam_degrees,
            softness,
            ..
        } = *self
        else {
            return 1.0;
        };
        let (outer, inner) = Self::cone_cosines(beam_degrees, softness);
        let c = out[0] * direction[0] + out[1] * direction[1] + out[2] * direction[2];
        let t = ((c - outer) * cone_inverse_width(outer, inner)).clamp(0.0, 1.0);
        t * t * (3.0 - 2.0 * t)
    }
}

/// 1 / (inner - outer), large for a hard edge (softness 0).
pub fn cone_inverse_width(outer: f64, inner: f64) -> f64 {
    1.0 / (inner - outer).max(1e-6)
}

/// One light as the renderer draws it.
#[derive(Debug, Clone, PartialEq)]
pub struct DirectLight {
    /// The name control messages move it by (`"light"` for a scene's single `light`,
    /// `"environment-N"` for the point basis).
    pub id: String,
    pub emitter: Emitter,
    /// Colour times intensity, linear RGB: irradiance at normal incidence (directional) or
    /// radiant intensity in W/sr (point).
    pub radiance: [f64; 3],
    /// Whether it casts shadows: of virtual objects, and of people when it is virtual.
    pub shadows: bool,
    /// A light the room really has (the scene's own `light`, the environment's point basis):
    /// on the phantoms, virtual objects' shadows take its light away from the video. A
    /// virtual light (`lights`, flashlights) instead adds its light to the video there.
    pub real: bool,
}

/// How shadow maps are made and read: the map's side in texels, the side of the PCF grid
/// (1, 2 or 4: 1, 4 or 16 bilinear comparisons), and how often people moving redraw them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShadowSettings {
    pub size: u32,
    pub pcf_grid: u32,
    /// The most times a second that people moving (or a new silhouette) redraw the maps of
    /// the virtual lights they cast shadows in; 0: every frame that changes them. Every
    /// user's frame brings the people's newest positions, so without a limit a session of n
    /// users redraws the shared maps n times per frame period.
    pub people_hz: f64,
}

impl Default for ShadowSettings {
    /// 2048 texels a side, one bilinear comparison (2x2 texels): chosen from
    /// `mrdome bench lights` (BENCHMARKS.md), where the map's size sets the error along shadow
    /// edges (each doubling takes a third off it) for 1.6 to 5.3 ms a frame from 256 to 2048
    /// texels at 640x480 on lavapipe, and more comparisons only blur the edge further from the
    /// hard-shadow reference for 1.4 to 8.5 ms more.
    ///
    /// People's shadows are redrawn at most 15 times a second: redrawing a map with someone
    /// near the light in it cost 23 ms at 2048 texels on lavapipe (`bench lights`), and at
    /// 15 Hz a person's shadow trails them by at most 67 ms (15 fps is also the rate the load
    /// tests run clients at).
    fn default() -> Self {
        Self {
            size: 2048,
            pcf_grid: 1,
            people_hz: 15.0,
        }
    }
}

impl DirectLight {
    /// The light a validated [`LightSpec`] describes (directions normalised).
    pub fn from_spec(spec: &LightSpec) -> Self {
        let v = |a: [f32; 3]| a.map(f64::from);
        let unit = |a: [f32; 3]| {
            let d = v(a);
            let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt().max(1e-30);
            d.map(|c| c / len)
        };
        let scaled = |color: [f32; 3], intensity: f32| v(color).map(|c| c * f64::from(intensity));
        match spec {
            LightSpec::Directional {
                id,
                direction,
                color,
                intensity,
                shadows,
                real,
            } => Self {
                id: id.clone(),
                emitter: Emitter::Directional {
                    toward: unit(*direction).map(|c| -c),
                },
                radiance: scaled(*color, *intensity),
                shadows: *shadows,
                real: *real,
            },
            LightSpec::Point {
                id,
                position,
                color,
                intensity,
                radius,
                shadows,
                real,
            } => Self {
                id: id.clone(),
                emitter: Emitter::Point {
                    position: v(*position),
                    radius: radius.map(f64::from),
                },
                radiance: scaled(*color, *intensity),
                shadows: *shadows,
                real: *real,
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
            } => Self {
                id: id.clone(),
                emitter: Emitter::Spot {
                    position: v(*position),
                    radius: radius.map(f64::from),
                    direction: unit(*direction),
                    beam_degrees: f64::from(*beam_degrees),
                    softness: f64::from(*softness),
                },
                radiance: scaled(*color, *intensity),
                shadows: *shadows,
                real: *real,
            },
        }
    }

    /// The irradiance this light gives a point `world` with unit normal `n`, unshadowed: the
    /// f64 form of `lights.wgsl`'s `direct_irradiance` for one light.
    pub fn irradiance(&self, world: [f64; 3], n: [f64; 3]) -> [f64; 3] {
        let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
        let (l, falloff) = match self.emitter {
            Emitter::Directional { toward } => (toward, 1.0),
            Emitter::Point { position, radius }
            | Emitter::Spot {
                position, radius, ..
            } => {
                let d = [0, 1, 2].map(|i| position[i] - world[i]);
                let d2 = dot(d, d);
                let len = d2.sqrt().max(1e-15);
                // Radius 0 reaches nothing; the GPU floors it at 1 mm.
                let window = radius.map_or(1.0, |r| {
                    let x = (d2 * d2 / r.max(1e-3).powi(4)).min(1.0);
                    (1.0 - x).powi(2)
                });
                (
                    d.map(|v| v / len),
                    window / d2.max(MIN_LIGHT_DISTANCE_M * MIN_LIGHT_DISTANCE_M),
                )
            }
        };
        let cosine = dot(n, l).max(0.0);
        let cone = self.emitter.cone_factor(l.map(|v| -v));
        self.radiance.map(|c| c * falloff * cosine * cone)
    }
}

/// The lights users control in a running session, shared by every session (which change them
/// with `set_light` and `remove_light`) and the render thread (which draws the newest).
#[derive(Debug)]
pub struct SceneLights {
    /// The version (one more with each change), the lights, and the environment's point basis
    /// lights drawn after them (shadowed directional lights).
    state: std::sync::Mutex<LightsState>,
}

#[derive(Debug)]
struct LightsState {
    version: u64,
    lights: Vec<LightSpec>,
    environment_lights: usize,
}

impl SceneLights {
    /// The scene's own lights, and how many point basis lights its environment adds.
    pub fn new(lights: Vec<LightSpec>, environment_lights: usize) -> Self {
        Self {
            state: std::sync::Mutex::new(LightsState {
                version: 0,
                lights,
                environment_lights,
            }),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, LightsState> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Every controllable light now.
    pub fn current(&self) -> Vec<LightSpec> {
        self.lock().lights.clone()
    }

    /// The lights of another scene, whose environment adds `environment_lights`: `lights`, then
    /// every light `kept` picks that still fits the limits, in order (a user's flashlight
    /// survives a change of scene where there is room for it). Returns every light now.
    pub fn rebase(
        &self,
        lights: Vec<LightSpec>,
        environment_lights: usize,
        kept: impl Fn(&LightSpec) -> bool,
    ) -> Vec<LightSpec> {
        let mut state = self.lock();
        let carried: Vec<LightSpec> = state.lights.iter().filter(|l| kept(l)).cloned().collect();
        state.environment_lights = environment_lights;
        let mut next = lights;
        for light in carried {
            if next.iter().any(|l| l.id() == light.id()) {
                continue;
            }
            next.push(light);
            if Self::check(&next, environment_lights).is_err() {
                next.pop();
            }
        }
        state.lights = next;
        state.version += 1;
        state.lights.clone()
    }

    /// Adds `light`, or replaces the one with its id; returns every light now.
    ///
    /// # Errors
    /// When the lights would be more than [`MAX_LIGHTS`] or need more than
    /// [`MAX_SHADOW_LAYERS`] shadow maps, with the environment's lights; nothing changes then.
    pub fn set(&self, light: LightSpec) -> Result<Vec<LightSpec>, String> {
        let mut state = self.lock();
        let mut next = state.lights.clone();
        match next.iter_mut().find(|l| l.id() == light.id()) {
            Some(slot) => *slot = light,
            None => next.push(light),
        }
        Self::check(&next, state.environment_lights)?;
        state.lights = next;
        state.version += 1;
        Ok(state.lights.clone())
    }

    /// Replaces every light `replaced` picks with `lights`, in their order, and keeps the
    /// others after them, in one change: how a session restores or rolls back its operator's
    /// lights while its users' flashlights stay. Returns every light now.
    ///
    /// # Errors
    /// When two of the lights would share an id, or past the limits of [`SceneLights::set`];
    /// nothing changes then.
    pub fn replace(
        &self,
        lights: Vec<LightSpec>,
        replaced: impl Fn(&LightSpec) -> bool,
    ) -> Result<Vec<LightSpec>, String> {
        let mut state = self.lock();
        let mut next = lights;
        next.extend(state.lights.iter().filter(|l| !replaced(l)).cloned());
        Self::validate(&next, state.environment_lights)?;
        state.lights = next;
        state.version += 1;
        Ok(state.lights.clone())
    }

    /// Whether `lights` could be a scene's lights, with `environment_lights` point basis lights
    /// of its environment: no two with one id, and within the limits of [`SceneLights::set`].
    ///
    /// # Errors
    /// What is wrong, for the operator.
    pub fn validate(lights: &[LightSpec], environment_lights: usize) -> Result<(), String> {
        let mut ids: Vec<&str> = lights.iter().map(LightSpec::id).collect();
        ids.sort_unstable();
        if let Some(pair) = ids.windows(2).find(|w| w[0] == w[1]) {
            return Err(format!("two lights have id {:?}", pair[0]));
        }
        Self::check(lights, environment_lights)
    }

    /// Whether `next`, with the environment's lights, fits the limits.
    fn check(next: &[LightSpec], environment_lights: usize) -> Result<(), String> {
        let count = next.len() + environment_lights;
        if count > MAX_LIGHTS {
            return Err(format!(
                "at most {MAX_LIGHTS} lights in all ({environment_lights} of them the environment's)"
            ));
        }
        let layers: usize = next
            .iter()
            .map(|l| shadow_layers(&DirectLight::from_spec(l)))
            .sum::<usize>()
            + environment_lights;
        if layers > MAX_SHADOW_LAYERS {
            return Err(format!(
                "the lights would need {layers} shadow maps, at most {MAX_SHADOW_LAYERS} fit (a point light or a spot over {WIDEST_SPOT_MAP_DEGREES} degrees takes 6, other lights 1)"
            ));
        }
        Ok(())
    }

    /// Removes the light with this id; returns every light now.
    ///
    /// # Errors
    /// When no light has this id.
    pub fn remove(&self, id: &str) -> Result<Vec<LightSpec>, String> {
        let mut state = self.lock();
        let before = state.lights.len();
        state.lights.retain(|l| l.id() != id);
        if state.lights.len() == before {
            let ids: Vec<&str> = state.lights.iter().map(LightSpec::id).collect();
            return Err(format!("no light has id {id:?} (the lights are {ids:?})"));
        }
        state.version += 1;
        Ok(state.lights.clone())
    }

    /// The lights if they changed since version `*seen`, updating it: one lock per frame.
    pub fn newer_than(&self, seen: &mut u64) -> Option<Vec<LightSpec>> {
        let state = self.lock();
        (state.version != *seen).then(|| {
            *seen = state.version;
            state.lights.clone()
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_point_light_falls_off_with_distance_squared_and_ends_at_its_radius() {
        let light = DirectLight {
            id: "lamp".into(),
            emitter: Emitter::Point {
                position: [0.0, 2.0, 0.0],
                radius: Some(4.0),
            },
            radiance: [8.0; 3],
            shadows: false,
            real: false,
        };
        let up = [0.0, 1.0, 0.0];
        let at = |y: f64| light.irradiance([0.0, 2.0 - y, 0.0], up)[0];
        // Far inside the radius the window is ~1: inverse square.
        let window = |d: f64| (1.0 - (d / 4.0f64).powi(4)).powi(2);
        assert!((at(1.0) - 8.0 * window(1.0)).abs() < 1e-12);
        assert!((at(0.5) / at(1.0) - 4.0 * window(0.5) / window(1.0)).abs() < 1e-9);
        assert_eq!(at(4.0), 0.0);
        assert_eq!(at(5.0), 0.0);
        // At distance 0 (a light on the surface): finite, floored.
        let on = light.irradiance([0.0, 2.0, 0.0], up)[0];
        assert!(
            on.is_finite() && on == 0.0,
            "no direction to the light: no cosine"
        );
        let near = at(1e-6);
        // 1 / 0.01^2: the floor.
        assert!(near.is_finite() && (near - 8.0 / 1e-4).abs() < 1e-6 * near);
    }

    #[test]
    fn a_spot_lights_its_cone_and_fades_over_its_soft_edge() {
        let spot = |beam_degrees, softness| DirectLight {
            id: "torch".into(),
            emitter: Emitter::Spot {
                position: [0.0, 1.0, 0.0],
                radius: None,
                direction: [0.0, -1.0, 0.0],
                beam_degrees,
                softness,
            },
            radiance: [1.0; 3],
            shadows: false,
            real: false,
        };
        // A floor point at angle a off the axis, lit by a facing spot one metre above.
        let at = |light: &DirectLight, degrees: f64| {
            let x = degrees.to_radians().tan();
            let d2 = 1.0 + x * x;
            // Undo the cosine and the inverse square: what the cone lets through.
            light.irradiance([x, 0.0, 0.0], [0.0, 1.0, 0.0])[0] * d2 * d2.sqrt()
        };
        let hard = spot(60.0, 0.0);
        assert!((at(&hard, 29.0) - 1.0).abs() < 1e-9);
        assert_eq!(at(&hard, 31.0), 0.0);
        let soft = spot(60.0, 0.5);
        assert!(
            (at(&soft, 14.0) - 1.0).abs() < 1e-9,
            "inside the inner cone"
        );
        let mid = at(&soft, 22.5);
        assert!(mid > 0.05 && mid < 0.95, "on the soft edge: {mid}");
        assert_eq!(at(&soft, 30.5), 0.0);
        // Beam 0 lights nothing; beam 180 the whole half-space below.
        assert_eq!(at(&spot(0.0, 0.0), 0.0), 0.0);
        assert!((at(&spot(180.0, 0.0), 80.0) - 1.0).abs() < 1e-9);
        let behind = spot(180.0, 0.0).irradiance([0.0, 2.0, 0.0], [0.0, -1.0, 0.0]);
        assert_eq!(behind, [0.0; 3]);
    }

    /// A point light above the origin, shadowed or not.
    fn lamp(id: &str, shadows: bool) -> LightSpec {
        LightSpec::Point {
            id: id.into(),
            position: [0.0, 2.0, 0.0],
            color: [1.0; 3],
            intensity: 1.0,
            radius: None,
            shadows,
            real: false,
        }
    }

    #[test]
    fn session_lights_are_added_replaced_and_removed_within_the_limits() {
        let lights = SceneLights::new(Vec::new(), 4);
        let mut seen = 0;
        assert!(lights.newer_than(&mut seen).is_none());
        assert_eq!(lights.set(lamp("a", true)).map(|l| l.len()), Ok(1));
        assert_eq!(
            lights.set(lamp("a", false)).map(|l| l.len()),
            Ok(1),
            "replaced"
        );
        assert_eq!(lights.newer_than(&mut seen).map(|l| l.len()), Some(1));
        assert!(lights.newer_than(&mut seen).is_none());
        // 4 environment maps + 6 + 6 = 16 fit; a third cube does not.
        lights.set(lamp("b", true)).expect("b");
        lights.set(lamp("c", true)).expect("c");
        assert!(
            lights
                .set(lamp("d", true))
                .expect_err("too many maps")
                .contains("shadow maps")
        );
        assert_eq!(lights.current().len(), 3, "a refused light changes nothing");
        assert!(lights.remove("zz").expect_err("unknown").contains("\"zz\""));
        assert_eq!(lights.remove("a").map(|l| l.len()), Ok(2));
        for i in 0..10 {
            lights
                .set(lamp(&format!("n{i}"), false))
                .expect("unshadowed");
        }
        assert!(
            lights
                .set(lamp("last", false))
                .expect_err("17 lights")
                .contains("at most 16")
        );
    }

    #[test]
    fn replacing_some_lights_keeps_the_others_after_them_in_one_change() {
        let ids =
            |lights: &[LightSpec]| lights.iter().map(|l| l.id().to_owned()).collect::<Vec<_>>();
        let lights = SceneLights::new(vec![lamp("a", false), lamp("torch-1", false)], 4);
        lights.set(lamp("b", false)).expect("b");
        let mut seen = 0;
        lights.newer_than(&mut seen);
        let torch = |l: &LightSpec| !l.id().starts_with("torch-");
        let now = lights
            .replace(vec![lamp("c", false), lamp("a", false)], torch)
            .expect("fits");
        assert_eq!(ids(&now), ["c", "a", "torch-1"]);
        assert_eq!(
            lights.newer_than(&mut seen).map(|l| ids(&l)),
            Some(ids(&now))
        );
        assert!(lights.newer_than(&mut seen).is_none(), "one change");
        // A kept light's id among the new ones, or lights past the limits, change nothing.
        let err = lights
            .replace(vec![lamp("torch-1", false)], torch)
            .expect_err("two torch-1");
        assert!(err.contains("\"torch-1\""), "{err}");
        let cubes = vec![lamp("x", true), lamp("y", true), lamp("z", true)];
        let err = lights.replace(cubes, torch).expect_err("4 + 18 maps");
        assert!(err.contains("shadow maps"), "{err}");
        assert_eq!(ids(&lights.current()), ["c", "a", "torch-1"]);
    }

    #[test]
    fn rebasing_on_another_scene_keeps_the_users_lights_that_fit() {
        let ids =
            |lights: &[LightSpec]| lights.iter().map(|l| l.id().to_owned()).collect::<Vec<_>>();
        let lights = SceneLights::new(vec![lamp("a", false)], 0);
        lights.set(lamp("torch-1", true)).expect("6 maps");
        lights.set(lamp("torch-2", true)).expect("12 maps");
        let mut seen = 0;
        lights.newer_than(&mut seen);
        let torch = |l: &LightSpec| l.id().starts_with("torch-");
        // The new scene's environment takes 4 maps and its own light 6: one torch still fits.
        let now = lights.rebase(vec![lamp("b", true)], 4, torch);
        assert_eq!(ids(&now), ["b", "torch-1"]);
        assert_eq!(
            lights.newer_than(&mut seen).map(|l| ids(&l)),
            Some(ids(&now))
        );
        // The new limits hold from now on.
        let err = lights.set(lamp("c", true)).expect_err("4 + 6 + 6 + 6 maps");
        assert!(err.contains("shadow maps"), "{err}");
        // A torch whose id the new scene uses gives way to the scene's light.
        let now = lights.rebase(vec![lamp("torch-1", false)], 0, torch);
        assert_eq!(ids(&now), ["torch-1"]);
    }

    #[test]
    fn a_directional_light_follows_the_cosine_and_lights_no_back_face() {
        let light = DirectLight {
            id: "sun".into(),
            emitter: Emitter::Directional {
                toward: [0.0, 1.0, 0.0],
            },
            radiance: [2.0, 1.0, 0.5],
            shadows: true,
            real: true,
        };
        let tilted = [0.6, 0.8, 0.0];
        assert_eq!(light.irradiance([5.0; 3], tilted), [1.6, 0.8, 0.4]);
        assert_eq!(light.irradiance([0.0; 3], [0.0, -1.0, 0.0]), [0.0; 3]);
    }
}
