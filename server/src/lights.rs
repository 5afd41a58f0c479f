//! Direct lights: what the renderer lights surfaces with besides ambient and SH environment
//! light. A scene's own `light`, and the brightest regions of its environment as median-cut
//! directional lights (`sh::point_basis`), become [`DirectLight`]s; `gpu::lights` uploads them
//! with their shadow maps, and [`DirectLight::irradiance`] is the f64 reference of what
//! `lights.wgsl` computes for an unshadowed point.

/// Most direct lights a scene may have (the size of `lights.wgsl`'s array).
pub const MAX_LIGHTS: usize = 16;
/// Most of them that may cast shadows (layers of the shadow-map array).
pub const MAX_SHADOWED_LIGHTS: usize = 8;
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
}

/// One light as the renderer draws it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DirectLight {
    pub emitter: Emitter,
    /// Colour times intensity, linear RGB: irradiance at normal incidence (directional) or
    /// radiant intensity in W/sr (point).
    pub radiance: [f64; 3],
    /// Whether virtual objects cast shadows in it (directional lights only, for now).
    pub shadows: bool,
}

/// How shadow maps are made and read: the map's side in texels and the side of the PCF grid
/// (1, 2 or 4: 1, 4 or 16 bilinear comparisons).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ShadowSettings {
    pub size: u32,
    pub pcf_grid: u32,
}

impl Default for ShadowSettings {
    fn default() -> Self {
        Self {
            size: 1024,
            pcf_grid: 2,
        }
    }
}

impl DirectLight {
    /// The irradiance this light gives a point `world` with unit normal `n`, unshadowed: the
    /// f64 form of `lights.wgsl`'s `direct_irradiance` for one light.
    pub fn irradiance(&self, world: [f64; 3], n: [f64; 3]) -> [f64; 3] {
        let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
        let (l, falloff) = match self.emitter {
            Emitter::Directional { toward } => (toward, 1.0),
            Emitter::Point { position, radius } => {
                let d = [0, 1, 2].map(|i| position[i] - world[i]);
                let d2 = dot(d, d);
                let len = d2.sqrt().max(1e-15);
                let window = radius.map_or(1.0, |r| {
                    let x = (d2 * d2 / r.powi(4)).min(1.0);
                    (1.0 - x).powi(2)
                });
                (
                    d.map(|v| v / len),
                    window / d2.max(MIN_LIGHT_DISTANCE_M * MIN_LIGHT_DISTANCE_M),
                )
            }
        };
        let cosine = dot(n, l).max(0.0);
        self.radiance.map(|c| c * falloff * cosine)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_point_light_falls_off_with_distance_squared_and_ends_at_its_radius() {
        let light = DirectLight {
            emitter: Emitter::Point {
                position: [0.0, 2.0, 0.0],
                radius: Some(4.0),
            },
            radiance: [8.0; 3],
            shadows: false,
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
    fn a_directional_light_follows_the_cosine_and_lights_no_back_face() {
        let light = DirectLight {
            emitter: Emitter::Directional {
                toward: [0.0, 1.0, 0.0],
            },
            radiance: [2.0, 1.0, 0.5],
            shadows: true,
        };
        let tilted = [0.6, 0.8, 0.0];
        assert_eq!(light.irradiance([5.0; 3], tilted), [1.6, 0.8, 0.4]);
        assert_eq!(light.irradiance([0.0; 3], [0.0, -1.0, 0.0]), [0.0; 3]);
    }
}
