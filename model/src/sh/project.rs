//! Projection of an environment map onto real SH: L_i = sum over texels of L(d) Y_i(d) dOmega,
//! accumulated in f64, with DESIGN's solid angles.
//!
//! [`project_direct`] evaluates the basis at every texel: the reference, simple enough to trust.
//! [`project`] gives the same sum (to rounding) about five times faster by using the grid's
//! structure: along one row theta is fixed, so each Y_i is a trigonometric polynomial in phi of
//! degree at most the order n. Each row is first reduced to its 2n + 1 Fourier sums
//! A_k = sum_x L(x) g_k(phi_x), g = (1, cos phi, sin phi, ..., cos n phi, sin n phi), from a
//! column table; the row's Y_i are expanded in the same g_k exactly by a discrete Fourier
//! transform of Y_i at 2n + 1 equally spaced phi, and L_i += dOmega_row sum_k B_ik A_k. A texel
//! then costs 3 (2n + 1) multiply-adds instead of a basis evaluation and 3 (n + 1)^2.

use super::ShError;
use super::basis::{MAX_ORDER, ShCoefficients, coefficient_count, sh_basis};
use super::envmap::EnvironmentMap;

/// Projects `map` onto SH of `order` (0 to [`MAX_ORDER`]) by per-row Fourier sums.
///
/// # Errors
/// [`ShError::Order`] above [`MAX_ORDER`].
pub fn project(map: &EnvironmentMap, order: usize) -> Result<ShCoefficients, ShError> {
    if order > MAX_ORDER {
        return Err(ShError::Order { order });
    }
    let grid = map.grid();
    let width = map.width() as usize;
    let terms = 2 * order + 1;
    let count = coefficient_count(order);

    // g_k(phi_x) for every column, row-major by column.
    let mut columns = vec![0.0; width * terms];
    for (x, g) in columns.chunks_exact_mut(terms).enumerate() {
        let phi = grid.sin_phi[x].atan2(grid.cos_phi[x]);
        g[0] = 1.0;
        for m in 1..=order {
            let (s, c) = (m as f64 * phi).sin_cos();
            g[2 * m - 1] = c;
            g[2 * m] = s;
        }
    }

    // The phi at which each row's Y_i are sampled for their Fourier expansion, and g_k there.
    let sample_phi: Vec<f64> = (0..terms)
        .map(|j| std::f64::consts::TAU * j as f64 / terms as f64)
        .collect();
    let sample_g: Vec<[f64; 2 * MAX_ORDER + 1]> = sample_phi
        .iter()
        .map(|phi| {
            let mut g = [0.0; 2 * MAX_ORDER + 1];
            g[0] = 1.0;
            for m in 1..=order {
                let (s, c) = (m as f64 * phi).sin_cos();
                g[2 * m - 1] = c;
                g[2 * m] = s;
            }
            g
        })
        .collect();

    let mut total = vec![[0.0f64; 3]; count];
    let mut sums = vec![[0.0f64; 3]; terms];
    let mut samples = vec![[0.0f64; coefficient_count(MAX_ORDER)]; terms];
    for (y, row) in map.texels().chunks_exact(width).enumerate() {
        sums.iter_mut().for_each(|s| *s = [0.0; 3]);
        for (texel, g) in row.iter().zip(columns.chunks_exact(terms)) {
            let l = texel.map(f64::from);
            for (sum, gk) in sums.iter_mut().zip(g) {
                sum[0] += l[0] * gk;
                sum[1] += l[1] * gk;
                sum[2] += l[2] * gk;
            }
        }
        let (st, ct) = (grid.sin_theta[y], grid.cos_theta[y]);
        for (phi, out) in sample_phi.iter().zip(samples.iter_mut()) {
            let (sp, cp) = phi.sin_cos();
            sh_basis(order, [st * sp, ct, -st * cp], out);
        }
        let w = grid.solid_angle[y];
        for (i, t) in total.iter_mut().enumerate() {
            for k in 0..terms {
                // Fourier coefficient k of Y_i along this row.
                let scale = if k == 0 { 1.0 } else { 2.0 } / terms as f64;
                let b: f64 = samples
                    .iter()
                    .zip(&sample_g)
                    .map(|(f, g)| f[i] * g[k])
                    .sum::<f64>()
                    * scale;
                for c in 0..3 {
                    t[c] += w * b * sums[k][c];
                }
            }
        }
    }
    ShCoefficients::new(order, total)
}

/// Projects `map` onto SH of `order` by evaluating the basis at every texel centre: the
/// reference for [`project`].
///
/// # Errors
/// [`ShError::Order`] above [`MAX_ORDER`].
pub fn project_direct(map: &EnvironmentMap, order: usize) -> Result<ShCoefficients, ShError> {
    if order > MAX_ORDER {
        return Err(ShError::Order { order });
    }
    let grid = map.grid();
    let width = map.width() as usize;
    let count = coefficient_count(order);
    let mut total = vec![[0.0f64; 3]; count];
    let mut y_i = [0.0; coefficient_count(MAX_ORDER)];
    for (y, row) in map.texels().chunks_exact(width).enumerate() {
        let mut row_sum = vec![[0.0f64; 3]; count];
        for (x, texel) in row.iter().enumerate() {
            sh_basis(order, grid.direction(x, y), &mut y_i);
            for (s, b) in row_sum.iter_mut().zip(&y_i) {
                for c in 0..3 {
                    s[c] += f64::from(texel[c]) * b;
                }
            }
        }
        for (t, s) in total.iter_mut().zip(&row_sum) {
            for c in 0..3 {
                t[c] += grid.solid_angle[y] * s[c];
            }
        }
    }
    ShCoefficients::new(order, total)
}
