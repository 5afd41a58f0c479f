//! DESIGN's hard cases: a sun 10^5 times the sky, an all-black map, non-finite texels, a 2x1
//! map and an 8192x4096 map.

use super::*;
use crate::sh::probes::sun_and_sky;
use crate::sh::window::{self, hanning_weights, min_irradiance};
use crate::sh::{
    ShError, Window, exact_irradiance, fibonacci_sphere, irradiance, irradiance_error, project,
};

/// Lowest irradiance over channels at a dense Fibonacci set (independent of the window
/// search's own normals and refinement).
fn dense_min(c: &crate::sh::ShCoefficients) -> f64 {
    fibonacci_sphere(20_000)
        .iter()
        .map(|n| irradiance(c, *n).into_iter().fold(f64::INFINITY, f64::min))
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn a_sun_1e5_times_the_sky_rings_and_auto_windowing_fixes_it() {
    // A 2.5 degree sun whose radiance is 10^5 times the zenith sky's.
    let texels = sun_and_sky(256, 128, [0.3, 0.5, -0.8], 2.5f64.to_radians(), 1e5);
    let map = EnvironmentMap::new(256, 128, texels).expect("map");
    for order in [2, 3, 4] {
        let c = project(&map, order).expect("project");
        let raw_min = dense_min(&c);
        assert!(
            raw_min < 0.0,
            "order {order}: unwindowed irradiance should go negative"
        );
        let (windowed, applied) = window::apply(Window::Auto, &c).expect("auto");
        let width = applied.hanning_width.expect("a window was needed");
        let min = dense_min(&windowed);
        assert!(min >= 0.0, "order {order}: auto-windowed minimum {min}");
        // The least such window: a slightly wider one rings again.
        let wider = c.scaled_by_band(&hanning_weights(width * 1.02, order));
        assert!(
            min_irradiance(&wider).0 < 0.0,
            "order {order}: W {width} is not the least"
        );
        eprintln!("order {order}: unwindowed min {raw_min:.1}, auto Hanning W = {width:.4}");
    }
    // The mean (DC) survives any window.
    let c = project(&map, 2).expect("project");
    let (w, _) = window::apply(Window::Hanning { width: 3.0 }, &c).expect("hanning");
    assert_eq!(w.get(0, 0), c.get(0, 0));
    assert!(window::apply(Window::Hanning { width: -1.0 }, &c).is_err());
}

#[test]
fn auto_windowing_leaves_a_non_negative_set_alone_and_refuses_a_negative_dc() {
    let map = map_of(64, 32, |d| [(1.0 + 0.3 * d[0]) as f32; 3]);
    let c = project(&map, 2).expect("project");
    let (w, applied) = window::apply(Window::Auto, &c).expect("auto");
    assert_eq!(applied.hanning_width, None);
    assert_eq!(w, c);
    let negative = crate::sh::ShCoefficients::new(0, vec![[-1.0, 1.0, 1.0]]).expect("c");
    assert!(matches!(
        window::apply(Window::Auto, &negative),
        Err(ShError::Parameter(_))
    ));
}

#[test]
fn an_all_black_map_gives_zeros_everywhere() {
    let map = EnvironmentMap::constant(64, 32, [0.0; 3]).expect("map");
    let c = project(&map, 4).expect("project");
    assert!(c.as_slice().iter().flatten().all(|v| *v == 0.0));
    assert_eq!(irradiance(&c, [0.0, 1.0, 0.0]), [0.0; 3]);
    let (w, applied) = window::apply(Window::Auto, &c).expect("auto");
    assert_eq!((w, applied.hanning_width), (c.clone(), None));
    let err = irradiance_error(&map, &c, 400);
    assert_eq!((err.mean, err.max), (0.0, 0.0));
    assert_eq!(exact_irradiance(&map, &[[1.0, 0.0, 0.0]]), vec![[0.0; 3]]);
}

#[test]
fn non_finite_texels_are_refused_clearly() {
    for (bad, what) in [
        (f32::NAN, "NaN"),
        (f32::INFINITY, "infinite"),
        (f32::NEG_INFINITY, "infinite"),
    ] {
        let mut texels = vec![[1.0f32; 3]; 256 * 128];
        texels[256 * 70 + 3][2] = bad;
        let err = EnvironmentMap::new(256, 128, texels).expect_err("refused");
        let text = err.to_string();
        assert!(
            text.contains("(x 3, y 70)") && text.contains(what) && text.contains("blue"),
            "{text}"
        );
    }
}

#[test]
fn a_2x1_map_projects_and_lights() {
    // Two texels on the equator, looking along -x and +x.
    let map = EnvironmentMap::new(2, 1, vec![[1.0, 0.0, 0.0], [0.0, 0.0, 2.0]]).expect("map");
    assert!((map.texel_direction(0, 0)[0] + 1.0).abs() < 1e-15);
    let omega = map.texel_solid_angle(0);
    assert!((omega - std::f64::consts::PI * std::f64::consts::PI).abs() < 1e-12);
    let c = project(&map, 4).expect("project");
    assert!(c.as_slice().iter().flatten().all(|v| v.is_finite()));
    // L11 = sum L Y11 dOmega = 0.488603 x: -1 for red's texel, +1 for blue's.
    let y11 = 0.5 * (3.0 / std::f64::consts::PI).sqrt();
    assert!((c.get(1, 1)[0] + y11 * omega).abs() < 1e-12);
    assert!((c.get(1, 1)[2] - 2.0 * y11 * omega).abs() < 1e-12);
    let (w, _) = window::apply(Window::Auto, &c).expect("auto");
    assert!(dense_min(&w) >= 0.0);
}

#[test]
fn an_8192x4096_map_projects_accurately() {
    // L = 1 + 0.5 y + 0.25 x: L00 = 2 sqrt(pi), L1-1 = 0.5 sqrt(4 pi / 3), L11 = 0.25 sqrt(4 pi / 3).
    let (w, h) = (8192u32, 4096u32);
    let sin_phi: Vec<f32> = (0..w)
        .map(|x| (std::f64::consts::TAU * ((f64::from(x) + 0.5) / f64::from(w) - 0.5)).sin() as f32)
        .collect();
    let mut texels = Vec::with_capacity((w * h) as usize);
    for y in 0..h {
        let theta = std::f64::consts::PI * (f64::from(y) + 0.5) / f64::from(h);
        let (st, ct) = (theta.sin() as f32, theta.cos() as f32);
        texels.extend(sin_phi.iter().map(|sp| {
            let v = 1.0 + 0.5 * ct + 0.25 * st * sp;
            [v, v, v]
        }));
    }
    let map = EnvironmentMap::new(w, h, texels).expect("map");
    let c = project(&map, 2).expect("project");
    let root_pi = std::f64::consts::PI.sqrt();
    let l1 = (4.0 * std::f64::consts::PI / 3.0).sqrt();
    // f32 texels (7 digits) and the grid's quadrature (1.5e-7 at H = 4096).
    let expect = [
        (0, 0, 2.0 * root_pi),
        (1, -1, 0.5 * l1),
        (1, 1, 0.25 * l1),
        (1, 0, 0.0),
        (2, 0, 0.0),
    ];
    for (l, m, want) in expect {
        let got = c.get(l, m)[0];
        assert!((got - want).abs() < 1e-6, "L{l}{m} = {got} vs {want}");
    }
    let e = irradiance(&c, [0.0, 1.0, 0.0])[1];
    let want = std::f64::consts::PI * (1.0 + 0.5 * 2.0 / 3.0);
    assert!((e - want).abs() < 1e-5, "E(+y) = {e} vs {want}");
}
