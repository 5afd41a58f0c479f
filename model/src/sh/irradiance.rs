//! Irradiance E(n) = integral of L(w) max(n . w, 0) dw from SH coefficients, and exactly from a
//! map, and the error of the one against the other.
//!
//! The clamped cosine is zonal, so by Funk-Hecke E(n) = sum_lm A_l L_lm Y_lm(n) with
//! A_0 = pi, A_1 = 2 pi / 3, A_2 = pi / 4, A_3 = 0, A_4 = -pi / 24 ([`irradiance`]). At order 2
//! this is Ramamoorthi & Hanrahan's equation 13 with c1..c5 ([`irradiance_eq13`]); a diffuse
//! surface of albedo rho reflects rho E / pi. The error metric ([`irradiance_error`]) compares
//! luminance (Rec. 709 weights on linear RGB) at a Fibonacci sphere of normals against the
//! cosine-weighted sum over every texel ([`exact_irradiance`], f64, O(texels x normals)).

use super::basis::{MAX_ORDER, ShCoefficients};
use super::envmap::EnvironmentMap;

/// A_l: SH coefficients of the clamped cosine max(cos theta, 0) per band, times
/// sqrt(4 pi / (2l + 1)) (the Funk-Hecke factor), for l = 0..=4.
pub const CLAMPED_COSINE_BANDS: [f64; MAX_ORDER + 1] = [
    std::f64::consts::PI,
    2.0 * std::f64::consts::PI / 3.0,
    std::f64::consts::PI / 4.0,
    0.0,
    -std::f64::consts::PI / 24.0,
];

/// Ramamoorthi & Hanrahan's c1..c5 (`../shared/data/README.md`).
pub const RH_C: [f64; 5] = [0.429043, 0.511664, 0.743125, 0.886227, 0.247708];

/// Rec. 709 luminance of linear RGB.
pub fn luminance(rgb: [f64; 3]) -> f64 {
    0.2126 * rgb[0] + 0.7152 * rgb[1] + 0.0722 * rgb[2]
}

/// The irradiance coefficients A_l L_lm: evaluating them as an SH function gives E(n).
pub fn irradiance_coefficients(radiance: &ShCoefficients) -> ShCoefficients {
    radiance.scaled_by_band(&CLAMPED_COSINE_BANDS)
}

/// E(n) by band convolution, for any order (`normal` is normalised first and must not be zero).
pub fn irradiance(radiance: &ShCoefficients, normal: [f64; 3]) -> [f64; 3] {
    irradiance_coefficients(radiance).evaluate(normalised(normal))
}

/// E(n) by Ramamoorthi & Hanrahan's equation 13 from the nine order-2 coefficients.
pub fn irradiance_eq13(l: &[[f64; 3]; 9], normal: [f64; 3]) -> [f64; 3] {
    let [x, y, z] = normalised(normal);
    let [c1, c2, c3, c4, c5] = RH_C;
    std::array::from_fn(|c| {
        let k = |i: usize| l[i][c];
        c1 * k(8) * (x * x - y * y) + c3 * k(6) * z * z + c4 * k(0) - c5 * k(6)
            + 2.0 * c1 * (k(4) * x * y + k(7) * x * z + k(5) * y * z)
            + 2.0 * c2 * (k(3) * x + k(1) * y + k(2) * z)
    })
}

fn normalised(d: [f64; 3]) -> [f64; 3] {
    let n = d.iter().map(|v| v * v).sum::<f64>().sqrt();
    if n > 0.0 { d.map(|v| v / n) } else { d }
}

/// `count` unit vectors spread evenly over the sphere (a Fibonacci spiral about +y).
pub fn fibonacci_sphere(count: usize) -> Vec<[f64; 3]> {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..count)
        .map(|i| {
            let y = 1.0 - (2.0 * i as f64 + 1.0) / count as f64;
            let r = (1.0 - y * y).max(0.0).sqrt();
            let (s, c) = (golden * i as f64).sin_cos();
            [r * c, y, r * s]
        })
        .collect()
}

/// The exact irradiance of `map` at each normal: sum over texels of L max(n . d, 0) dOmega.
pub fn exact_irradiance(map: &EnvironmentMap, normals: &[[f64; 3]]) -> Vec<[f64; 3]> {
    let grid = map.grid();
    let width = map.width() as usize;
    normals
        .iter()
        .map(|n| {
            let n = normalised(*n);
            let mut total = [0.0; 3];
            for (y, row) in map.texels().chunks_exact(width).enumerate() {
                let (st, ct) = (grid.sin_theta[y], grid.cos_theta[y]);
                let mut sum = [0.0; 3];
                for (x, texel) in row.iter().enumerate() {
                    let cos = n[0] * st * grid.sin_phi[x] + n[1] * ct - n[2] * st * grid.cos_phi[x];
                    if cos > 0.0 {
                        for c in 0..3 {
                            sum[c] += f64::from(texel[c]) * cos;
                        }
                    }
                }
                for c in 0..3 {
                    total[c] += grid.solid_angle[y] * sum[c];
                }
            }
            total
        })
        .collect()
}

/// How far SH irradiance is from the exact one, on luminance, over a set of normals.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct IrradianceError {
    /// mean |E_sh - E| / mean E.
    pub mean: f64,
    /// max |E_sh - E| / max E.
    pub max: f64,
    /// Lowest SH irradiance (luminance) seen at the normals: negative where the SH rings.
    pub min_sh: f64,
    pub normals: usize,
}

/// Error of `radiance`'s irradiance against `map`'s exact irradiance at a Fibonacci sphere of
/// `normals` normals. For an all-black map both errors are 0 where the SH is 0 too.
pub fn irradiance_error(
    map: &EnvironmentMap,
    radiance: &ShCoefficients,
    normals: usize,
) -> IrradianceError {
    let dirs = fibonacci_sphere(normals);
    let exact = exact_irradiance(map, &dirs);
    irradiance_error_against(radiance, &dirs, &exact)
}

/// As [`irradiance_error`], against exact irradiances already computed at `normals`.
pub fn irradiance_error_against(
    radiance: &ShCoefficients,
    normals: &[[f64; 3]],
    exact: &[[f64; 3]],
) -> IrradianceError {
    let conv = irradiance_coefficients(radiance);
    let (mut diff_sum, mut diff_max, mut e_sum, mut e_max) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    let mut min_sh = f64::INFINITY;
    for (n, e) in normals.iter().zip(exact) {
        let sh = luminance(conv.evaluate(*n));
        let e = luminance(*e);
        let diff = (sh - e).abs();
        diff_sum += diff;
        diff_max = diff_max.max(diff);
        e_sum += e;
        e_max = e_max.max(e);
        min_sh = min_sh.min(sh);
    }
    let ratio = |d: f64, e: f64| {
        if e > 0.0 {
            d / e
        } else if d > 0.0 {
            f64::INFINITY
        } else {
            0.0
        }
    };
    IrradianceError {
        mean: ratio(diff_sum, e_sum),
        max: ratio(diff_max, e_max),
        min_sh,
        normals: normals.len(),
    }
}
