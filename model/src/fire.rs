//! A virtual fire: a seeded, deterministic particle system whose light is a few point lights.
//!
//! Each particle lives a cycle after cycle: born on a disc at the fire's base, it rises at its
//! own speed with a sideways drift and a wobble, shrinks, and fades from yellow-white to deep
//! red. Everything about a cycle comes from a hash of (seed, particle, cycle), so the fire at
//! time t is a pure function of t: two servers, two users, or a test and the renderer see the
//! same flames, and nothing accumulates.
//!
//! The fire lights the scene as `groups` point lights, regrouped every frame: k-means over the
//! live particles' positions (weighted by brightness, a few Lloyd iterations from the previous
//! frame's centres), each group a light at its weighted centroid with the group's summed
//! emission. The total flickers because the particles' brightness does.

use crate::lights::{DirectLight, Emitter};
use crate::rng::{self, hash};

/// Most particles a fire may have.
pub const MAX_PARTICLES: usize = 2000;
/// Most light groups.
pub const MAX_GROUPS: usize = 16;
/// Lloyd iterations per frame (from the previous frame's centres, a few suffice).
const LLOYD_ITERATIONS: usize = 4;

/// The fire as the scene file gives it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FireSettings {
    /// Centre of the fire's base, metres.
    pub position: [f64; 3],
    pub particles: usize,
    /// Point lights its light is split into (1 to 16).
    pub groups: usize,
    pub seed: u64,
    /// Radius of the base disc, metres.
    pub radius: f64,
    /// How high the flames reach, metres.
    pub height: f64,
    /// Radiant intensity of the whole fire at full brightness, W/sr, and its colour.
    pub intensity: f64,
    pub color: [f64; 3],
    /// How far its light reaches (the lights' radius), metres.
    pub reach: f64,
}

/// One particle at one moment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Particle {
    pub position: [f64; 3],
    /// Sprite half-size, metres.
    pub size: f64,
    /// Emitted colour times brightness (linear; the sprite's radiance and the light's share).
    pub emission: [f64; 3],
}

/// The fire's state between frames: the light groups' centres, kept so that groups move
/// smoothly instead of jumping between frames.
#[derive(Debug, Clone)]
pub struct Fire {
    pub settings: FireSettings,
    centres: Vec<[f64; 3]>,
}

/// Uniform in [0, 1) from (seed, particle, cycle, draw).
fn uniform(seed: u64, particle: u64, cycle: i64, draw: u64) -> f64 {
    let key = hash(
        seed ^ hash(particle.wrapping_mul(0x1000_0000_01b3) ^ hash(cycle as u64 ^ (draw << 56))),
    );
    rng::unit_f64(key)
}

impl Fire {
    pub fn new(settings: FireSettings) -> Self {
        let groups = settings.groups.clamp(1, MAX_GROUPS);
        // Start the groups spread up the flame's axis.
        let p = settings.position;
        let centres = (0..groups)
            .map(|g| {
                let a = std::f64::consts::TAU * g as f64 / groups as f64;
                let h = settings.height * (0.2 + 0.6 * (g as f64 + 0.5) / groups as f64);
                [
                    p[0] + 0.3 * settings.radius * a.cos(),
                    p[1] + h,
                    p[2] + 0.3 * settings.radius * a.sin(),
                ]
            })
            .collect();
        Self { settings, centres }
    }

    /// Every particle at time `t` seconds.
    pub fn particles(&self, t: f64) -> Vec<Particle> {
        let s = &self.settings;
        (0..s.particles as u64)
            .map(|i| {
                let life = 0.6 + 0.6 * uniform(s.seed, i, -1, 0);
                let phase = life * uniform(s.seed, i, -1, 1);
                let cycle_f = (t + phase) / life;
                let cycle = cycle_f.floor() as i64;
                let age = cycle_f - cycle as f64; // 0 at birth, 1 at death
                let r = |draw| uniform(s.seed, i, cycle, draw);
                let angle = std::f64::consts::TAU * r(0);
                let radius = s.radius * r(1).sqrt();
                let rise = s.height * (0.7 + 0.6 * r(2));
                let drift = [
                    0.25 * s.radius * (r(3) - 0.5),
                    0.25 * s.radius * (r(4) - 0.5),
                ];
                // Flames narrow toward the top; they wobble as they rise.
                let narrowing = 1.0 - 0.6 * age;
                let wobble = 0.08 * s.radius * (std::f64::consts::TAU * (3.0 * age + r(5))).sin();
                let position = [
                    s.position[0] + (radius * angle.cos()) * narrowing + drift[0] * age + wobble,
                    s.position[1] + rise * age,
                    s.position[2] + (radius * angle.sin()) * narrowing + drift[1] * age,
                ];
                // Bright and yellow-white young, fading to deep red.
                let brightness = (1.0 - age) * (age * 12.0).min(1.0) * (0.6 + 0.4 * r(6));
                let tint = [1.0, 0.75 - 0.5 * age, 0.4 - 0.38 * age];
                let emission = std::array::from_fn(|c| s.color[c] * tint[c] * brightness);
                Particle {
                    position,
                    size: s.radius * (0.35 - 0.2 * age) * (0.8 + 0.4 * r(7)),
                    emission,
                }
            })
            .collect()
    }

    /// The fire's point lights for these particles: the groups regrouped (k-means from the
    /// last frame's centres), each at its brightness-weighted centroid, together
    /// `intensity` times the particles' mean brightness. Moves the kept centres.
    pub fn lights(&mut self, particles: &[Particle]) -> Vec<DirectLight> {
        let weight = |p: &Particle| p.emission.iter().sum::<f64>();
        let total: f64 = particles.iter().map(weight).sum();
        let k = self.centres.len();
        let mut members = vec![0usize; particles.len()];
        for _ in 0..LLOYD_ITERATIONS {
            for (m, p) in members.iter_mut().zip(particles) {
                *m = nearest(&self.centres, p.position);
            }
            let mut sums = vec![([0.0f64; 3], 0.0f64); k];
            for (m, p) in members.iter().zip(particles) {
                let w = weight(p);
                for c in 0..3 {
                    sums[*m].0[c] += p.position[c] * w;
                }
                sums[*m].1 += w;
            }
            for (centre, (sum, w)) in self.centres.iter_mut().zip(&sums) {
                if *w > 0.0 {
                    *centre = sum.map(|v| v / w);
                }
            }
        }
        let scale = self.scale();
        (0..k)
            .map(|g| {
                let mut emission = [0.0; 3];
                for (m, p) in members.iter().zip(particles) {
                    if *m == g {
                        for (e, pe) in emission.iter_mut().zip(p.emission) {
                            *e += pe;
                        }
                    }
                }
                DirectLight {
                    id: format!("fire-{g}"),
                    emitter: Emitter::Point {
                        position: self.centres[g],
                        radius: Some(self.settings.reach),
                    },
                    radiance: emission.map(|e| if total > 0.0 { e * scale } else { 0.0 }),
                    shadows: false,
                    // A virtual fire: its light is added to the real surfaces.
                    real: false,
                }
            })
            .collect()
    }
}

impl Fire {
    /// Radiant intensity per unit of particle emission: full brightness is what an average
    /// particle gives at its brightest, times the particle count, `intensity` in all.
    fn scale(&self) -> f64 {
        self.settings.intensity / (0.8 * 0.5 * self.settings.particles.max(1) as f64)
    }

    /// The fire's light as one point light per particle: the reference its `groups` lights
    /// approximate (`mrdome bench lights`). Together they hold the same light.
    pub fn particle_lights(&self, particles: &[Particle]) -> Vec<DirectLight> {
        let scale = self.scale();
        particles
            .iter()
            .enumerate()
            .map(|(i, p)| DirectLight {
                id: format!("particle-{i}"),
                emitter: Emitter::Point {
                    position: p.position,
                    radius: Some(self.settings.reach),
                },
                radiance: p.emission.map(|e| e * scale),
                shadows: false,
                real: false,
            })
            .collect()
    }
}

fn nearest(centres: &[[f64; 3]], p: [f64; 3]) -> usize {
    let d2 = |c: &[f64; 3]| (0..3).map(|i| (c[i] - p[i]).powi(2)).sum::<f64>();
    (0..centres.len())
        .min_by(|a, b| d2(&centres[*a]).total_cmp(&d2(&centres[*b])))
        .unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings(groups: usize) -> FireSettings {
        FireSettings {
            position: [0.0, 0.0, 0.0],
            particles: 400,
            groups,
            seed: 7,
            radius: 0.25,
            height: 0.8,
            intensity: 6.0,
            color: [1.0, 0.6, 0.25],
            reach: 6.0,
        }
    }

    #[test]
    fn the_fire_at_a_moment_is_the_same_every_time_and_rises() {
        let fire = Fire::new(settings(4));
        assert_eq!(fire.particles(3.25), Fire::new(settings(4)).particles(3.25));
        let other = Fire::new(FireSettings {
            seed: 8,
            ..settings(4)
        });
        assert_ne!(fire.particles(3.25), other.particles(3.25));
        let ps = fire.particles(3.25);
        assert_eq!(ps.len(), 400);
        for p in &ps {
            assert!(p.position[1] >= 0.0 && p.position[1] <= 0.8 * 1.3 + 1e-9);
            assert!(p.emission.iter().all(|e| e.is_finite() && *e >= 0.0));
            assert!(p.size > 0.0);
        }
        // Young particles are low and bright, old ones high and dim: brightness falls with
        // height on average.
        let (low, high): (Vec<_>, Vec<_>) = ps.iter().partition(|p| p.position[1] < 0.3);
        let mean = |v: &[&Particle]| v.iter().map(|p| p.emission[0]).sum::<f64>() / v.len() as f64;
        assert!(mean(&low) > mean(&high), "{} {}", mean(&low), mean(&high));
    }

    #[test]
    fn the_lights_hold_the_fires_light_in_k_groups_and_flicker() {
        for k in [1, 2, 4, 8, 16] {
            let mut fire = Fire::new(settings(k));
            let ps = fire.particles(1.0);
            let lights = fire.lights(&ps);
            assert_eq!(lights.len(), k);
            // However it is split, the total is the same.
            let total: f64 = lights.iter().map(|l| l.radiance[0]).sum();
            let mut one = Fire::new(settings(1));
            let single: f64 = one.lights(&ps).iter().map(|l| l.radiance[0]).sum();
            assert!(
                (total - single).abs() < 1e-9 * single,
                "{k}: {total} against {single}"
            );
            // Every group sits inside the flames.
            for l in &lights {
                let Emitter::Point { position, .. } = l.emitter else {
                    panic!("a point light")
                };
                assert!(position[1] > 0.0 && position[1] < 1.1 && position[0].abs() < 0.4);
            }
        }
        let mut fire = Fire::new(settings(4));
        let totals: Vec<f64> = (0..30)
            .map(|f| {
                let ps = fire.particles(f64::from(f) / 30.0);
                fire.lights(&ps).iter().map(|l| l.radiance[0]).sum()
            })
            .collect();
        let (lo, hi) = totals
            .iter()
            .fold((f64::INFINITY, 0.0f64), |(a, b), t| (a.min(*t), b.max(*t)));
        assert!(hi > lo * 1.01, "it flickers: {lo} to {hi}");
        assert!(lo > 0.0);
    }
}
