//! Live environment light: captures streamed by a capture client (an equirectangular HDR image
//! of the room a few times a second) become the scene's SH light, and the light each frame
//! sees follows them smoothly.
//!
//! - [`Projection`] turns a map into the radiance coefficients that light the scene: projected
//!   at the scene's order, windowed as it asks, times its intensity. The scene's own probe
//!   goes through the same function, so a live capture of the same room lights exactly as the
//!   file did.
//! - [`EnvironmentFeed`] is where sessions publish projected captures and the render thread
//!   picks up the newest, without either waiting on the other.
//! - [`LiveLight`] is the render thread's light: each frame it moves the coefficients toward
//!   the newest capture by exponential smoothing with the scene's half-life, so that a capture
//!   that arrives with a jump (a lamp switched on, a cloud over the sun) brightens the
//!   virtual objects over a few frames instead of popping, and stops changing (and uploading)
//!   once it has arrived.

use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use super::{DirectionalLight, EnvironmentMap, ShCoefficients, ShError, Window};

/// How a map becomes the scene's radiance coefficients.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projection {
    pub order: usize,
    pub window: Window,
    /// Multiplies every coefficient (>= 0).
    pub intensity: f64,
    /// The brightest regions as directional lights, when the scene asks for them.
    pub points: Option<PointBasis>,
}

/// The environment's sharp light as median-cut directional lights (`sh::point_basis`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointBasis {
    /// Lights extracted, always this many (a capture with fewer regions of light pads with
    /// dark ones, so the renderer's light count never changes).
    pub count: usize,
    /// With SH for the rest of the light (`points+sh`), or the lights alone (`points`).
    pub with_sh: bool,
    /// With SH: the fraction of the sphere counted as bright.
    pub bright_fraction: f64,
}

/// A map as the scene uses it: SH radiance coefficients (zero with the point basis alone) and
/// the point basis lights.
#[derive(Debug, Clone, PartialEq)]
pub struct Projected {
    pub radiance: ShCoefficients,
    pub lights: Vec<DirectionalLight>,
}

impl Projection {
    /// The map's radiance coefficients and lights as the scene uses them.
    ///
    /// # Errors
    /// As [`super::project()`], [`super::window::apply`] and the point basis.
    pub fn project(&self, map: &EnvironmentMap) -> Result<Projected, ShError> {
        let scaled = |lights: Vec<DirectionalLight>, count: usize| {
            let mut lights: Vec<DirectionalLight> = lights
                .into_iter()
                .map(|l| DirectionalLight {
                    color: l.color.map(|c| c * self.intensity),
                    ..l
                })
                .collect();
            lights.resize(
                count,
                DirectionalLight {
                    direction: [0.0, 1.0, 0.0],
                    color: [0.0; 3],
                    solid_angle: 0.0,
                },
            );
            lights
        };
        match self.points {
            None => Ok(Projected {
                radiance: self.finish(&super::project(map, self.order)?)?,
                lights: Vec::new(),
            }),
            Some(p) if p.with_sh => {
                let split = super::points_plus_sh(map, p.count, self.order, p.bright_fraction)?;
                Ok(Projected {
                    radiance: self.finish(&split.remainder)?,
                    lights: scaled(split.lights, p.count),
                })
            }
            Some(p) => Ok(Projected {
                radiance: ShCoefficients::zeros(self.order)?,
                lights: scaled(super::median_cut(map, p.count)?, p.count),
            }),
        }
    }

    /// Coefficients given directly (a scene's `coefficients`), windowed and scaled.
    ///
    /// # Errors
    /// As [`super::window::apply`].
    pub fn finish(&self, radiance: &ShCoefficients) -> Result<ShCoefficients, ShError> {
        let (windowed, _) = super::window::apply(self.window, radiance)?;
        let scaled = windowed
            .as_slice()
            .iter()
            .map(|c| c.map(|v| v * self.intensity))
            .collect();
        ShCoefficients::new(self.order, scaled)
    }
}

/// The newest projected capture, shared by every session and the render thread.
#[derive(Debug, Default)]
pub struct EnvironmentFeed {
    latest: Mutex<Option<Projected>>,
    /// Bumped on every publish; 0 = nothing published yet.
    version: AtomicU64,
}

impl EnvironmentFeed {
    /// Makes `capture` the light every view moves toward from its next frame.
    pub fn publish(&self, capture: Projected) {
        let mut latest = self.latest.lock().unwrap_or_else(|e| e.into_inner());
        *latest = Some(capture);
        self.version.fetch_add(1, Ordering::Release);
    }

    /// The newest capture if it is newer than `*seen`, updating `*seen`. One atomic load when
    /// nothing is new, so the render thread can ask every frame.
    pub fn newer_than(&self, seen: &mut u64) -> Option<Projected> {
        let version = self.version.load(Ordering::Acquire);
        if version == *seen {
            return None;
        }
        *seen = version;
        self.latest
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }
}

/// The render thread's environment light: the coefficients frames are lit by, approaching the
/// newest capture.
#[derive(Debug, Clone)]
pub struct LiveLight {
    current: Vec<[f64; 3]>,
    target: Vec<[f64; 3]>,
    half_life_s: f64,
    last: Option<Instant>,
    settled: bool,
    /// The largest coefficient of the target and of the light when it was set.
    scale: f64,
}

/// The light has arrived when no coefficient is further from its target than this fraction of
/// the largest coefficient of the target or of the light it started from.
const SETTLED: f64 = 1e-6;

impl LiveLight {
    /// Starts at `initial` (the scene's probe), settled; `half_life_s` = 0 jumps to each
    /// capture at once.
    pub fn new(initial: &ShCoefficients, half_life_s: f64) -> Self {
        Self {
            current: initial.as_slice().to_vec(),
            target: initial.as_slice().to_vec(),
            half_life_s: half_life_s.max(0.0),
            last: None,
            settled: true,
            scale: 0.0,
        }
    }

    /// Moves toward `target` from now on. A capture of another order is refused (`false`);
    /// the scene's pipelines are built for its order.
    pub fn retarget(&mut self, target: &ShCoefficients) -> bool {
        if target.as_slice().len() != self.current.len() {
            return false;
        }
        self.target = target.as_slice().to_vec();
        self.scale = self
            .target
            .iter()
            .chain(&self.current)
            .flatten()
            .fold(0.0f64, |m, v| m.max(v.abs()));
        self.settled = false;
        true
    }

    /// The coefficients for a frame at `now`, when they changed since the last call (`None`:
    /// keep what the GPU has). The weight of the target after `dt` seconds is
    /// `1 - 2^(-dt / half_life)`, so the approach does not depend on the frame rate.
    pub fn advance(&mut self, now: Instant) -> Option<&[[f64; 3]]> {
        let dt = self.last.map_or(0.0, |last| {
            now.saturating_duration_since(last).as_secs_f64()
        });
        self.last = Some(now);
        if self.settled {
            return None;
        }
        let weight = if self.half_life_s > 0.0 {
            1.0 - (-dt / self.half_life_s).exp2()
        } else {
            1.0
        };
        let mut furthest = 0.0f64;
        for (c, t) in self.current.iter_mut().zip(&self.target) {
            for (v, goal) in c.iter_mut().zip(t) {
                *v += (goal - *v) * weight;
                furthest = furthest.max((goal - *v).abs());
            }
        }
        if furthest <= SETTLED * self.scale {
            self.current.clone_from(&self.target);
            self.settled = true;
        }
        Some(&self.current)
    }

    pub fn current(&self) -> &[[f64; 3]] {
        &self.current
    }
}

#[cfg(test)]
// A base instant; the tests move time by adding to it.
#[allow(clippy::disallowed_methods)]
mod tests {
    use std::time::Duration;

    use super::*;

    fn constant(order: usize, value: f64) -> ShCoefficients {
        let mut c = vec![[0.0; 3]; super::super::coefficient_count(order)];
        c[0] = [value; 3];
        ShCoefficients::new(order, c).expect("coefficients")
    }

    #[test]
    fn the_light_approaches_a_new_capture_by_its_half_life_whatever_the_frame_rate() {
        let start = Instant::now();
        for frames_per_second in [10u32, 60] {
            let mut light = LiveLight::new(&constant(2, 1.0), 0.5);
            assert!(
                light.advance(start).is_none(),
                "settled lights upload nothing"
            );
            assert!(light.retarget(&constant(2, 3.0)));
            let step = Duration::from_secs(1) / frames_per_second;
            let mut now = start;
            for _ in 0..frames_per_second / 2 {
                now += step;
                light.advance(now);
            }
            // Half a second is one half-life: half of the way from 1 to 3.
            let l00 = light.current()[0][0];
            // (60 fps steps are whole nanoseconds: 0.49999998 s in all.)
            assert!((l00 - 2.0).abs() < 1e-6, "{frames_per_second} fps: {l00}");
        }
    }

    #[test]
    fn the_light_settles_on_the_capture_and_stops_changing() {
        let start = Instant::now();
        let mut light = LiveLight::new(&constant(1, 1.0), 0.1);
        light.advance(start);
        light.retarget(&constant(1, 0.0));
        let mut now = start;
        let mut updates = 0;
        while light.advance(now).is_some() {
            updates += 1;
            now += Duration::from_millis(20);
            assert!(updates < 1000, "never settled");
        }
        assert_eq!(light.current()[0], [0.0; 3]);
        // 1e-6 of the way back takes about 20 half-lives: 2 s at 50 fps.
        assert!((90..=110).contains(&updates), "{updates} updates");
    }

    #[test]
    fn zero_half_life_jumps_and_a_capture_of_another_order_is_refused() {
        let mut light = LiveLight::new(&constant(2, 1.0), 0.0);
        assert!(!light.retarget(&constant(3, 5.0)));
        assert!(light.retarget(&constant(2, 5.0)));
        let now = Instant::now();
        assert_eq!(light.advance(now).map(|c| c[0]), Some([5.0; 3]));
        assert!(light.advance(now).is_none());
    }

    #[test]
    fn the_feed_hands_each_capture_over_once() {
        let feed = EnvironmentFeed::default();
        let mut seen = 0;
        assert!(feed.newer_than(&mut seen).is_none());
        let capture = |v| Projected {
            radiance: constant(1, v),
            lights: Vec::new(),
        };
        feed.publish(capture(2.0));
        feed.publish(capture(4.0));
        assert_eq!(
            feed.newer_than(&mut seen).map(|c| c.radiance.as_slice()[0]),
            Some([4.0; 3])
        );
        assert!(feed.newer_than(&mut seen).is_none());
    }

    #[test]
    fn a_point_basis_always_gives_its_count_of_lights_and_keeps_the_energy() {
        // A sky of 0.5 with a sun of 500 in one texel.
        let (w, h) = (64, 32);
        let mut texels = vec![[0.5f32; 3]; w * h];
        texels[8 * w + 40] = [500.0, 450.0, 400.0];
        let map = EnvironmentMap::new(w as u32, h as u32, texels).expect("map");
        let basis = |with_sh| Projection {
            order: 2,
            window: Window::None,
            intensity: 1.0,
            points: Some(PointBasis {
                count: 3,
                with_sh,
                bright_fraction: 0.001,
            }),
        };
        let alone = basis(false).project(&map).expect("points");
        assert_eq!(alone.lights.len(), 3);
        assert!(
            alone
                .radiance
                .as_slice()
                .iter()
                .flatten()
                .all(|c| *c == 0.0)
        );
        let split = basis(true).project(&map).expect("points+sh");
        assert_eq!(split.lights.len(), 3, "padded with dark lights");
        // The brightest light points at the sun's texel.
        let sun = map.texel_direction(40, 8);
        let d = split.lights[0].direction;
        let cos = sun[0] * d[0] + sun[1] * d[1] + sun[2] * d[2];
        assert!(cos > 0.999, "{d:?} against {sun:?}");
        // What the lights took out of the sky is what they hold: L00 of the whole map equals
        // the remainder's plus the lights' (each light's L00 is its colour times Y00).
        let whole = super::super::project(&map, 2).expect("projects").as_slice()[0][0];
        let y00 = 0.5 / std::f64::consts::PI.sqrt();
        let parts = split.radiance.as_slice()[0][0]
            + split.lights.iter().map(|l| l.color[0] * y00).sum::<f64>();
        assert!(
            (parts - whole).abs() < 1e-6 * whole,
            "{parts} against {whole}"
        );
    }

    #[test]
    fn a_probe_and_its_coefficients_project_alike() {
        let map = EnvironmentMap::constant(32, 16, [0.5, 1.0, 2.0]).expect("map");
        let projection = Projection {
            order: 2,
            window: Window::Auto,
            intensity: 2.0,
            points: None,
        };
        let from_map = projection.project(&map).expect("projects").radiance;
        let raw = super::super::project(&map, 2).expect("projects");
        assert_eq!(projection.finish(&raw).expect("windows"), from_map);
        // Constant radiance L: L00 = 2 sqrt(pi) L, times the intensity (to the quadrature
        // error of a 32x16 map).
        let expected = 2.0 * std::f64::consts::PI.sqrt() * 2.0;
        let l00 = from_map.as_slice()[0][1];
        assert!(
            (l00 - expected).abs() < 5e-3 * expected,
            "{l00} against {expected}"
        );
    }
}
