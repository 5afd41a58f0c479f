//! Environment maps to test and measure with: the shipped light probes (`.hdr` files in a
//! folder, such as `../shared/data/probes`) and synthetic sun-and-sky maps of any size.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};

use super::envmap::{EnvironmentMap, direction};

/// A sky that brightens towards the zenith with a warm horizon band, and a sun of angular
/// radius `sun_radius` (radians) at `sun` whose radiance is `ratio` times the zenith sky's.
pub fn sun_and_sky(
    width: u32,
    height: u32,
    sun: [f64; 3],
    sun_radius: f64,
    ratio: f32,
) -> Vec<[f32; 3]> {
    let norm = sun.iter().map(|v| v * v).sum::<f64>().sqrt();
    let sun = sun.map(|v| v / norm);
    let cos_radius = sun_radius.cos();
    let mut texels = Vec::with_capacity(width as usize * height as usize);
    for y in 0..height {
        for x in 0..width {
            let d = direction(
                (f64::from(x) + 0.5) / f64::from(width),
                (f64::from(y) + 0.5) / f64::from(height),
            );
            let cos: f64 = (0..3).map(|i| d[i] * sun[i]).sum();
            if cos >= cos_radius {
                texels.push([ratio; 3]);
            } else {
                let up = d[1].max(0.0) as f32;
                let band = (-8.0 * d[1] * d[1]).exp() as f32;
                let ground = if d[1] < 0.0 { 0.3 } else { 1.0 };
                texels.push([
                    ground * (0.4 + 0.6 * up + 0.5 * band),
                    ground * (0.5 + 0.5 * up + 0.3 * band),
                    ground * (0.9 + 0.1 * up + 0.1 * band),
                ]);
            }
        }
    }
    texels
}

/// The shipped probes, by name.
pub fn load_probes(dir: &Path) -> anyhow::Result<Vec<(String, EnvironmentMap)>> {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot list probes in {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "hdr"))
        .collect();
    paths.sort();
    if paths.is_empty() {
        bail!("no .hdr probes in {}", dir.display());
    }
    paths
        .iter()
        .map(|p| {
            let name = p
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            Ok((name, EnvironmentMap::load_hdr(p)?))
        })
        .collect()
}
