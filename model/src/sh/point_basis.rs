//! Point basis lights: the environment's light as directional lights found by median cut
//! (Debevec, "A median cut algorithm for light probe sampling", 2005), alone or for the sharp
//! part of the light with SH for the rest.
//!
//! [`median_cut`] splits the map into regions of equal luminous energy (luminance times solid
//! angle, from a summed-area table): the region with the most energy is cut across its longer
//! side (the width measured at its middle latitude) where the energies of the halves are equal,
//! until there are `count` regions (Debevec's 2^k for a power of two, any count otherwise). Each
//! region becomes a light at its energy-weighted mean direction with colour sum L dOmega: the
//! irradiance it gives a surface facing it.
//!
//! [`points_plus_sh`] keeps the sun out of the SH. Equal-energy cuts alone would slice a sun
//! that holds most of the energy into many regions, so the map is first split by a luminance
//! level tau, the level exceeded on `bright_fraction` of the sphere: sharp = L (Y - tau) / Y
//! where the luminance Y exceeds tau (else 0), soft = L - sharp (chromaticity is kept, the sum
//! is exact). The N brightest regions are the median cut of the sharp part into N lights; the
//! soft part, bounded by tau, is projected onto SH.

use super::ShError;
use super::basis::ShCoefficients;
use super::envmap::{EnvironmentMap, direction};
use super::project::project;

/// A light from far away: where it comes from and the irradiance it gives at normal incidence.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct DirectionalLight {
    /// Unit direction towards the light (the opposite of the way its light travels).
    pub direction: [f64; 3],
    /// Sum of radiance times solid angle over the region, linear RGB.
    pub color: [f64; 3],
    /// Solid angle of the region, steradians.
    pub solid_angle: f64,
}

impl DirectionalLight {
    /// The irradiance this light gives a surface with unit normal `n`.
    pub fn irradiance(&self, n: [f64; 3]) -> [f64; 3] {
        let cos: f64 = (0..3).map(|i| n[i] * self.direction[i]).sum();
        self.color.map(|c| c * cos.max(0.0))
    }
}

/// Sharp light as directional lights, the rest as SH.
#[derive(Debug, Clone, PartialEq)]
pub struct PointsPlusSh {
    /// The lights, brightest (most energy) first; lights with no energy are left out.
    pub lights: Vec<DirectionalLight>,
    /// SH projection of the soft remainder.
    pub remainder: ShCoefficients,
    /// The luminance level tau that separates sharp from soft.
    pub threshold: f64,
}

impl PointsPlusSh {
    /// Irradiance at unit normal `n`: the lights' plus the remainder's.
    pub fn irradiance(&self, n: [f64; 3]) -> [f64; 3] {
        let mut e = super::irradiance::irradiance(&self.remainder, n);
        for light in &self.lights {
            let l = light.irradiance(n);
            for c in 0..3 {
                e[c] += l[c];
            }
        }
        e
    }
}

/// The whole environment as `count` directional lights of equal energy.
///
/// # Errors
/// [`ShError::Parameter`] for a count of 0.
pub fn median_cut(map: &EnvironmentMap, count: usize) -> Result<Vec<DirectionalLight>, ShError> {
    if count == 0 {
        return Err(ShError::Parameter(
            "median cut needs at least one light".into(),
        ));
    }
    Ok(lights_of(map, map.texels(), count))
}

/// The `lights` brightest regions as directional lights and SH of `order` for the rest;
/// `bright_fraction` (in (0, 1)) of the sphere's solid angle counts as bright.
///
/// # Errors
/// [`ShError::Parameter`] for no lights or a fraction outside (0, 1); [`ShError::Order`].
pub fn points_plus_sh(
    map: &EnvironmentMap,
    lights: usize,
    order: usize,
    bright_fraction: f64,
) -> Result<PointsPlusSh, ShError> {
    if lights == 0 || !(bright_fraction > 0.0 && bright_fraction < 1.0) {
        return Err(ShError::Parameter(format!(
            "points plus SH needs at least one light and a bright fraction in (0, 1), got {lights} and {bright_fraction}"
        )));
    }
    let (w, h) = (map.width() as usize, map.height() as usize);
    let lum = |t: &[f32; 3]| super::irradiance::luminance(t.map(f64::from));
    let mut by_level: Vec<(f64, f64)> = (0..w * h)
        .map(|i| (lum(&map.texels()[i]), map.texel_solid_angle((i / w) as u32)))
        .collect();
    by_level.sort_by(|a, b| b.0.total_cmp(&a.0));
    let total: f64 = by_level.iter().map(|p| p.1).sum();
    let mut covered = 0.0;
    let mut threshold = 0.0;
    for (level, omega) in &by_level {
        covered += omega;
        threshold = *level;
        if covered >= bright_fraction * total {
            break;
        }
    }
    let mut sharp = Vec::with_capacity(w * h);
    let mut soft = Vec::with_capacity(w * h);
    for t in map.texels() {
        let y = lum(t);
        let keep = if y > threshold { threshold / y } else { 1.0 };
        let s = t.map(|c| (f64::from(c) * keep) as f32);
        soft.push(s);
        sharp.push(std::array::from_fn(|c| (t[c] - s[c]).max(0.0)));
    }
    let soft = EnvironmentMap::new(map.width(), map.height(), soft)?;
    let mut found = lights_of(map, &sharp, lights);
    found.retain(|l| l.color.iter().any(|c| *c > 0.0));
    found.sort_by(|a, b| lum_f64(b.color).total_cmp(&lum_f64(a.color)));
    Ok(PointsPlusSh {
        lights: found,
        remainder: project(&soft, order)?,
        threshold,
    })
}

fn lum_f64(c: [f64; 3]) -> f64 {
    super::irradiance::luminance(c)
}

/// A texel rectangle [x0, x1) x [y0, y1).
#[derive(Debug, Clone, Copy)]
struct Rect {
    x0: usize,
    x1: usize,
    y0: usize,
    y1: usize,
}

/// Median cut of `radiance` (laid out as `map`'s texels) into `count` lights.
fn lights_of(map: &EnvironmentMap, radiance: &[[f32; 3]], count: usize) -> Vec<DirectionalLight> {
    let (w, h) = (map.width() as usize, map.height() as usize);
    let omega: Vec<f64> = (0..map.height())
        .map(|y| map.texel_solid_angle(y))
        .collect();
    // Summed-area table of luminous energy: sat[(y) * (w + 1) + x] sums rows < y, columns < x.
    let mut sat = vec![0.0f64; (w + 1) * (h + 1)];
    for y in 0..h {
        let mut row = 0.0;
        for x in 0..w {
            row += super::irradiance::luminance(radiance[y * w + x].map(f64::from)) * omega[y];
            sat[(y + 1) * (w + 1) + x + 1] = sat[y * (w + 1) + x + 1] + row;
        }
    }
    let energy = |r: &Rect| {
        sat[r.y1 * (w + 1) + r.x1] - sat[r.y0 * (w + 1) + r.x1] - sat[r.y1 * (w + 1) + r.x0]
            + sat[r.y0 * (w + 1) + r.x0]
    };
    let mut regions = vec![Rect {
        x0: 0,
        x1: w,
        y0: 0,
        y1: h,
    }];
    while regions.len() < count {
        let Some((index, _)) = regions
            .iter()
            .enumerate()
            .filter(|(_, r)| r.x1 - r.x0 > 1 || r.y1 - r.y0 > 1)
            .max_by(|a, b| energy(a.1).total_cmp(&energy(b.1)))
        else {
            break;
        };
        let r = regions[index];
        let mid_theta = std::f64::consts::PI * (r.y0 + r.y1) as f64 / (2.0 * h as f64);
        let wide = (r.x1 - r.x0) as f64 / w as f64 * 2.0 * mid_theta.sin();
        let tall = (r.y1 - r.y0) as f64 / h as f64;
        let across_x = r.y1 - r.y0 == 1 || (r.x1 - r.x0 > 1 && wide >= tall);
        let (start, end) = if across_x { (r.x0, r.x1) } else { (r.y0, r.y1) };
        let part = |k: usize| {
            let half = if across_x {
                Rect { x1: k, ..r }
            } else {
                Rect { y1: k, ..r }
            };
            energy(&half)
        };
        let target = 0.5 * energy(&r);
        let k = if target > 0.0 {
            // First k whose lower part holds at least half, then the nearer of k - 1 and k.
            let (mut lo, mut hi) = (start + 1, end - 1);
            while lo < hi {
                let m = (lo + hi) / 2;
                if part(m) >= target {
                    hi = m
                } else {
                    lo = m + 1
                }
            }
            if lo > start + 1 && (target - part(lo - 1)) < (part(lo) - target) {
                lo - 1
            } else {
                lo
            }
        } else {
            (start + end) / 2
        };
        let (a, b) = if across_x {
            (Rect { x1: k, ..r }, Rect { x0: k, ..r })
        } else {
            (Rect { y1: k, ..r }, Rect { y0: k, ..r })
        };
        regions[index] = a;
        regions.push(b);
    }
    regions
        .iter()
        .map(|r| light_of(map, radiance, &omega, r))
        .collect()
}

fn light_of(
    map: &EnvironmentMap,
    radiance: &[[f32; 3]],
    omega: &[f64],
    r: &Rect,
) -> DirectionalLight {
    let w = map.width() as usize;
    let (mut color, mut centroid, mut solid_angle) = ([0.0f64; 3], [0.0f64; 3], 0.0);
    for y in r.y0..r.y1 {
        for x in r.x0..r.x1 {
            let l = radiance[y * w + x].map(f64::from);
            let d = map.texel_direction(x as u32, y as u32);
            let weight = super::irradiance::luminance(l) * omega[y];
            for c in 0..3 {
                color[c] += l[c] * omega[y];
                centroid[c] += weight * d[c];
            }
            solid_angle += omega[y];
        }
    }
    let norm = centroid.iter().map(|v| v * v).sum::<f64>().sqrt();
    let direction = if norm > 0.0 {
        centroid.map(|v| v / norm)
    } else {
        direction(
            (r.x0 + r.x1) as f64 / (2.0 * w as f64),
            (r.y0 + r.y1) as f64 / (2.0 * map.height() as f64),
        )
    };
    DirectionalLight {
        direction,
        color,
        solid_angle,
    }
}
