//! Tests of the SH module against analytic results, published figures, the shipped probes and
//! the hard cases of DESIGN.md; helpers shared by them.

mod hard_cases;
mod point_basis;
mod projection;
mod reference;
mod transfer;

use std::path::PathBuf;

use super::EnvironmentMap;

/// `../shared/data/probes` relative to the repository root.
pub(super) fn probes_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/probes")
}

/// `scenes/bunny_small.obj` in the repository.
pub(super) fn bunny_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scenes/bunny_small.obj")
}

/// Every shipped probe, by file name; fails when the folder is missing or empty.
pub(super) fn shipped_probes() -> Vec<(String, EnvironmentMap)> {
    let probes = super::probes::load_probes(&probes_dir()).expect("the shipped probes");
    assert!(probes.len() >= 5, "expected the five shipped probes");
    probes
}

/// A map whose texel (x, y) is `f(direction)`.
pub(super) fn map_of(w: u32, h: u32, f: impl Fn([f64; 3]) -> [f32; 3]) -> EnvironmentMap {
    let mut texels = Vec::with_capacity((w * h) as usize);
    for y in 0..h {
        for x in 0..w {
            texels.push(f(super::envmap::direction(
                (f64::from(x) + 0.5) / f64::from(w),
                (f64::from(y) + 0.5) / f64::from(h),
            )));
        }
    }
    EnvironmentMap::new(w, h, texels).expect("map")
}

/// Gauss-Legendre nodes and weights on [-1, 1] (Newton on P_n): exact for degree < 2n.
pub(super) fn gauss_legendre(n: usize) -> Vec<(f64, f64)> {
    (0..n)
        .map(|i| {
            let mut x = (std::f64::consts::PI * (i as f64 + 0.75) / (n as f64 + 0.5)).cos();
            let mut dp = 1.0;
            for _ in 0..100 {
                let (mut p0, mut p1) = (1.0, x);
                for k in 2..=n {
                    let p2 = ((2 * k - 1) as f64 * x * p1 - (k - 1) as f64 * p0) / k as f64;
                    (p0, p1) = (p1, p2);
                }
                dp = n as f64 * (x * p1 - p0) / (x * x - 1.0);
                let step = p1 / dp;
                x -= step;
                if step.abs() < 1e-16 {
                    break;
                }
            }
            (x, 2.0 / ((1.0 - x * x) * dp * dp))
        })
        .collect()
}
