//! Projection: orthonormality, constant and single-texel maps, rotation, fast path against the
//! per-texel reference.

use super::*;
use crate::sh::basis::{coefficient_count, index, sh_basis};
use crate::sh::{irradiance, project, project_direct};

/// The midpoint-rule sum of DESIGN's solid angles: 4 pi (pi / 2H) / sin(pi / 2H).
fn midpoint_sphere(h: u32) -> f64 {
    let half = std::f64::consts::PI / (2.0 * f64::from(h));
    4.0 * std::f64::consts::PI * half / half.sin()
}

#[test]
fn basis_is_orthonormal_by_exact_quadrature() {
    // Products of two band-4 functions have degree 8: 5 Gauss-Legendre nodes in z and 9 equal
    // steps in phi integrate them exactly; 12 x 24 leaves a margin.
    let mut gram = vec![[0.0f64; 25]; 25];
    let mut y = [0.0; 25];
    for (z, wz) in gauss_legendre(12) {
        for j in 0..24 {
            let phi = std::f64::consts::TAU * j as f64 / 24.0;
            let r = (1.0 - z * z).sqrt();
            sh_basis(4, [r * phi.cos(), r * phi.sin(), z], &mut y);
            let w = wz * std::f64::consts::TAU / 24.0;
            for a in 0..25 {
                for b in 0..25 {
                    gram[a][b] += w * y[a] * y[b];
                }
            }
        }
    }
    for (a, row) in gram.iter().enumerate() {
        for (b, value) in row.iter().enumerate() {
            let want = if a == b { 1.0 } else { 0.0 };
            assert!((value - want).abs() < 1e-13, "<Y{a}, Y{b}> = {value}");
        }
    }
}

#[test]
fn constant_radiance_gives_only_l00_up_to_the_grid_quadrature() {
    let l = 0.75f32;
    let map = EnvironmentMap::constant(256, 128, [l; 3]).expect("map");
    let c = project(&map, 4).expect("project");
    let l = f64::from(l);
    // DESIGN's solid angles sum to the midpoint rule, so L00 = 2 sqrt(pi) L times its excess
    // (pi^2 / 24H^2 = 2.5e-5 at H = 128); that value itself holds to 1e-12.
    let design = 2.0 * std::f64::consts::PI.sqrt() * l;
    let grid = l * midpoint_sphere(128) * 0.5 / std::f64::consts::PI.sqrt();
    for ch in c.get(0, 0) {
        assert!((ch - grid).abs() < 1e-12 * grid, "{ch} vs {grid}");
        assert!((ch / design - 1.0).abs() < 2.6e-5, "{ch} vs {design}");
    }
    // Odd terms cancel exactly on the symmetric grid; the m-even terms of even l >= 2 are the
    // grid's quadrature error, measured relative to L00 at 256x128: L20 2.8e-5, L22 4.9e-5,
    // L40 2.8e-5, L42 4.2e-5, L44 5.6e-5. Everything else is below 1e-15.
    let mut largest: f64 = 0.0;
    for i in 1..coefficient_count(4) {
        for ch in c.as_slice()[i] {
            largest = largest.max(ch.abs() / grid);
        }
    }
    assert!(largest < 6e-5, "largest non-DC coefficient {largest}");
    for i in [
        index(1, -1),
        index(1, 0),
        index(1, 1),
        index(2, -2),
        index(2, -1),
        index(2, 1),
    ] {
        assert!(
            c.as_slice()[i].iter().all(|v| v.abs() < 1e-14),
            "coefficient {i}"
        );
    }
    // E = pi L, to the same quadrature error.
    for n in fibonacci(50) {
        for e in irradiance(&c, n) {
            assert!((e / (std::f64::consts::PI * l) - 1.0).abs() < 5e-5, "{e}");
        }
    }
    // The error is the grid's, not the code's: it falls as 1 / H^2.
    let fine = project(
        &EnvironmentMap::constant(1024, 512, [1.0; 3]).expect("map"),
        2,
    )
    .expect("project");
    let coarse = project(
        &EnvironmentMap::constant(256, 128, [1.0; 3]).expect("map"),
        2,
    )
    .expect("project");
    let ratio = coarse.get(2, 0)[0] / fine.get(2, 0)[0];
    assert!((ratio - 16.0).abs() < 0.1, "quadrature error ratio {ratio}");
}

fn fibonacci(n: usize) -> Vec<[f64; 3]> {
    crate::sh::fibonacci_sphere(n)
}

#[test]
fn a_single_bright_texel_gives_the_basis_at_its_direction() {
    let (w, h, x, y) = (64u32, 32u32, 41u32, 9u32);
    let mut texels = vec![[0.0f32; 3]; (w * h) as usize];
    texels[(y * w + x) as usize] = [1000.0, 500.0, 250.0];
    let map = EnvironmentMap::new(w, h, texels).expect("map");
    let c = project(&map, 4).expect("project");
    let d = map.texel_direction(x, y);
    let mut basis = [0.0; 25];
    sh_basis(4, d, &mut basis);
    let omega = map.texel_solid_angle(y);
    for (i, b) in basis.iter().enumerate() {
        for (ch, scale) in [1000.0, 500.0, 250.0].iter().enumerate() {
            let want = scale * omega * b;
            let got = c.as_slice()[i][ch];
            assert!(
                (got - want).abs() < 1e-12 * scale * omega,
                "Y{i} ch{ch}: {got} vs {want}"
            );
        }
    }
}

#[test]
fn band_energies_are_unchanged_by_turning_the_map() {
    let map = map_of(128, 64, |d| {
        let v = 1.0 + 0.8 * d[0] - 0.3 * d[1] * d[2] + 2.0 * (d[2] * 6.0).sin().max(0.0);
        [v as f32, (0.5 * v) as f32, (v * v) as f32]
    });
    let c = project(&map, 4).expect("project");
    for columns in [1, 17, 64, -5] {
        let turned = project(&map.rotated_columns(columns), 4).expect("project");
        assert_ne!(
            turned.as_slice(),
            c.as_slice(),
            "the coefficients do change"
        );
        for l in 0..=4 {
            let (a, b) = (c.band_energy(l), turned.band_energy(l));
            for ch in 0..3 {
                assert!(
                    (a[ch] - b[ch]).abs() <= 1e-12 * a[ch].max(1e-300),
                    "band {l}: {a:?} {b:?}"
                );
            }
        }
    }
}

#[test]
fn fourier_projection_matches_the_per_texel_reference() {
    let maps = [
        map_of(37, 19, |d| {
            [
                (1.5 + d[0]) as f32,
                (d[1] * d[1]) as f32,
                (2.0 + d[2] * d[1]) as f32,
            ]
        }),
        map_of(2, 1, |d| [(1.0 + d[0]) as f32, 0.5, 0.0]),
        map_of(1, 1, |_| [3.0, 2.0, 1.0]),
        map_of(8, 3, |d| {
            [(d[0] * 40.0).sin().abs() as f32, 1.0, (d[1] + 1.0) as f32]
        }),
    ];
    for map in &maps {
        for order in 0..=4 {
            let fast = project(map, order).expect("fast");
            let slow = project_direct(map, order).expect("direct");
            let scale = slow.get(0, 0).iter().fold(1e-300f64, |a, b| a.max(b.abs()));
            for (a, b) in fast.as_slice().iter().zip(slow.as_slice()) {
                for ch in 0..3 {
                    assert!(
                        (a[ch] - b[ch]).abs() < 1e-12 * scale,
                        "{}x{} order {order}",
                        map.width(),
                        map.height()
                    );
                }
            }
        }
    }
    assert!(project(&maps[0], 5).is_err());
    assert!(project_direct(&maps[0], 5).is_err());
}
