//! Irradiance against published figures, the two formulas against each other, and the shipped
//! probes against their exact cosine integrals.

use super::*;
use crate::sh::irradiance::{CLAMPED_COSINE_BANDS, irradiance_coefficients};
use crate::sh::{
    ShCoefficients, exact_irradiance, fibonacci_sphere, irradiance, irradiance_eq13,
    irradiance_error, project,
};

use crate::sh::GRACE_CATHEDRAL as GRACE;

fn assert_close(got: [f64; 3], want: [f64; 3], tol: f64, what: &str) {
    for c in 0..3 {
        assert!(
            (got[c] - want[c]).abs() < tol,
            "{what}: {got:?} vs {want:?}"
        );
    }
}

#[test]
fn grace_table_gives_the_published_irradiance() {
    let grace = ShCoefficients::new(2, GRACE.to_vec()).expect("grace");
    let up = [1.0488, 0.7919, 1.2584];
    let down = [0.2506, 0.0755, 0.0304];
    assert_close(
        irradiance_eq13(&GRACE, [0.0, 1.0, 0.0]),
        up,
        1e-3,
        "eq. 13, +y",
    );
    assert_close(
        irradiance_eq13(&GRACE, [0.0, -1.0, 0.0]),
        down,
        1e-3,
        "eq. 13, -y",
    );
    assert_close(
        irradiance(&grace, [0.0, 1.0, 0.0]),
        up,
        1e-3,
        "convolution, +y",
    );
    assert_close(
        irradiance(&grace, [0.0, -2.0, 0.0]),
        down,
        1e-3,
        "convolution, -y",
    );
}

#[test]
fn equation_13_and_band_convolution_agree_at_order_2() {
    let grace = ShCoefficients::new(2, GRACE.to_vec()).expect("grace");
    for n in fibonacci_sphere(500) {
        // c1..c5 are A_l Y normalisations rounded to six digits.
        assert_close(
            irradiance_eq13(&GRACE, n),
            irradiance(&grace, n),
            2e-6,
            "at a normal",
        );
    }
    // The bands: A_l = 2 pi integral_0^1 P_l(t) t dt, by Gauss-Legendre on [0, 1].
    let legendre = |l: usize, t: f64| match l {
        0 => 1.0,
        1 => t,
        2 => 0.5 * (3.0 * t * t - 1.0),
        3 => 0.5 * (5.0 * t * t * t - 3.0 * t),
        _ => (35.0 * t.powi(4) - 30.0 * t * t + 3.0) / 8.0,
    };
    for (l, want) in CLAMPED_COSINE_BANDS.iter().enumerate() {
        let a: f64 = gauss_legendre(8)
            .iter()
            .map(|(x, w)| {
                let t = 0.5 * (x + 1.0);
                0.5 * w * std::f64::consts::TAU * legendre(l, t) * t
            })
            .sum();
        assert!((a - want).abs() < 1e-14, "A_{l} = {a} vs {want}");
    }
    let order4 =
        ShCoefficients::new(4, (0..25).map(|i| [i as f64, 1.0, -2.0]).collect()).expect("order 4");
    let conv = irradiance_coefficients(&order4);
    assert_eq!(conv.get(3, 1), [0.0; 3], "A_3 = 0");
    assert_eq!(conv.get(4, 0)[1], -std::f64::consts::PI / 24.0);
}

#[test]
fn every_shipped_probe_stays_under_7_percent_at_order_2() {
    for (name, map) in shipped_probes() {
        let c = project(&map, 2).expect("project");
        let err = irradiance_error(&map, &c, 400);
        eprintln!(
            "{name}: order-2 irradiance error mean {:.3} %, max {:.3} %",
            100.0 * err.mean,
            100.0 * err.max
        );
        assert_eq!(err.normals, 400);
        assert!(err.mean < 0.07, "{name}: mean {}", err.mean);
        assert!(err.max < 0.07, "{name}: max {}", err.max);
        // Higher orders do no worse on the mean (A_3 = 0, A_4 adds the next even band).
        let err4 = irradiance_error(&map, &project(&map, 4).expect("project"), 400);
        assert!(
            err4.mean <= err.mean * 1.001,
            "{name}: order 4 mean {}",
            err4.mean
        );
    }
}

#[test]
fn auto_windowing_keeps_every_probe_non_negative_at_every_order() {
    let dense = fibonacci_sphere(20_000);
    for (name, map) in shipped_probes() {
        for order in 1..=4 {
            let c = project(&map, order).expect("project");
            let (w, applied) = crate::sh::window::apply(crate::sh::Window::Auto, &c).expect("auto");
            let min = dense
                .iter()
                .flat_map(|n| irradiance(&w, *n))
                .fold(f64::INFINITY, f64::min);
            assert!(min >= 0.0, "{name} order {order} ({applied}): {min}");
        }
    }
}

#[test]
fn exact_irradiance_of_a_linear_map_is_analytic() {
    // L = 1 + 0.5 y: E(n) = pi + (2 pi / 3) 0.5 n_y, up to the grid's quadrature error.
    let map = map_of(512, 256, |d| [(1.0 + 0.5 * d[1]) as f32; 3]);
    let normals = [
        [0.0, 1.0, 0.0],
        [0.0, -1.0, 0.0],
        [1.0, 0.0, 0.0],
        [0.6, 0.0, -0.8],
    ];
    for (n, e) in normals.iter().zip(exact_irradiance(&map, &normals)) {
        let want = std::f64::consts::PI + std::f64::consts::PI / 3.0 * n[1];
        // Half of the texels straddle the terminator of the clamped cosine: 1e-4 at 512x256.
        assert!(
            (e[0] - want).abs() < 1e-4 * want,
            "{n:?}: {} vs {want}",
            e[0]
        );
        let sh = irradiance(&project(&map, 2).expect("project"), *n)[0];
        assert!((sh - want).abs() < 1e-4 * want, "{n:?}: SH {sh} vs {want}");
    }
}
