//! Median cut and points plus SH.

use super::*;
use crate::sh::irradiance::luminance;
use crate::sh::probes::sun_and_sky;
use crate::sh::{
    exact_irradiance, fibonacci_sphere, irradiance, median_cut, points_plus_sh, project,
};

fn total_energy(map: &EnvironmentMap) -> [f64; 3] {
    let mut e = [0.0; 3];
    for y in 0..map.height() {
        for x in 0..map.width() {
            let t = map.texel(x, y);
            for c in 0..3 {
                e[c] += f64::from(t[c]) * map.texel_solid_angle(y);
            }
        }
    }
    e
}

fn angle(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3)
        .map(|i| a[i] * b[i])
        .sum::<f64>()
        .clamp(-1.0, 1.0)
        .acos()
}

#[test]
fn median_cut_splits_the_energy_evenly_and_keeps_all_of_it() {
    let map = map_of(128, 64, |d| {
        let v = 0.2 + (d[1].max(0.0) * 3.0) + 5.0 * (d[0] * 9.0).sin().max(0.0);
        [v as f32, (0.7 * v) as f32, 0.4]
    });
    let total = total_energy(&map);
    for count in [1, 2, 7, 16] {
        let lights = median_cut(&map, count).expect("cut");
        assert_eq!(lights.len(), count);
        for (c, want) in total.iter().enumerate() {
            let sum: f64 = lights.iter().map(|l| l.color[c]).sum();
            assert!(
                (sum - want).abs() < 1e-9 * want,
                "count {count}: {sum} vs {want}"
            );
        }
        let omega: f64 = lights.iter().map(|l| l.solid_angle).sum();
        let sphere: f64 = (0..64).map(|y| 128.0 * map.texel_solid_angle(y)).sum();
        assert!(
            (omega - sphere).abs() < 1e-12 * sphere,
            "the regions tile the map"
        );
        if count == 16 {
            // A power of two: every region holds 1/16 of the luminous energy, to a texel.
            let each = luminance(total) / 16.0;
            for l in &lights {
                assert!(
                    (luminance(l.color) - each).abs() < 0.25 * each,
                    "{:?}",
                    l.color
                );
                let norm: f64 = l.direction.iter().map(|v| v * v).sum::<f64>().sqrt();
                assert!((norm - 1.0).abs() < 1e-12);
            }
        }
    }
    assert!(median_cut(&map, 0).is_err());
    // More regions than texels: as many as there are texels.
    let tiny = EnvironmentMap::constant(2, 1, [1.0; 3]).expect("map");
    assert_eq!(median_cut(&tiny, 8).expect("cut").len(), 2);
}

#[test]
fn points_plus_sh_takes_the_sun_into_lights() {
    let sun = [0.3, 0.5, -0.8];
    let norm = (0.09f64 + 0.25 + 0.64).sqrt();
    let sun = sun.map(|v| v / norm);
    let map = EnvironmentMap::new(
        256,
        128,
        sun_and_sky(256, 128, sun, 2.5f64.to_radians(), 1e5),
    )
    .expect("map");
    let split = points_plus_sh(&map, 4, 2, 1.0 / 64.0).expect("split");
    assert_eq!(split.lights.len(), 4);
    for l in &split.lights {
        assert!(
            angle(l.direction, sun) < 3f64.to_radians(),
            "light at {:?}",
            l.direction
        );
    }
    // The lights hold the sun, less the sky-level pedestal under it.
    let mut sun_energy = 0.0;
    for y in 0..map.height() {
        for x in 0..map.width() {
            if map.texel(x, y)[0] >= 1e5 {
                sun_energy += 1e5 * map.texel_solid_angle(y);
            }
        }
    }
    let lights: f64 = split.lights.iter().map(|l| luminance(l.color)).sum();
    assert!(
        lights > 0.999 * sun_energy && lights < sun_energy,
        "{lights} vs {sun_energy}"
    );
    // The remainder is soft: its SH irradiance no longer rings below zero...
    for n in fibonacci_sphere(4000) {
        assert!(
            irradiance(&split.remainder, n).iter().all(|e| *e >= 0.0),
            "at {n:?}"
        );
    }
    // ...and points plus SH is far closer to the exact irradiance than SH alone.
    let normals = fibonacci_sphere(400);
    let exact = exact_irradiance(&map, &normals);
    let sh = project(&map, 2).expect("project");
    let (mut err_split, mut err_sh, mut sum) = (0.0, 0.0, 0.0);
    for (n, e) in normals.iter().zip(&exact) {
        err_split += (luminance(split.irradiance(*n)) - luminance(*e)).abs();
        err_sh += (luminance(irradiance(&sh, *n)) - luminance(*e)).abs();
        sum += luminance(*e);
    }
    eprintln!(
        "sun map: SH alone {:.2} %, points plus SH {:.2} %",
        100.0 * err_sh / sum,
        100.0 * err_split / sum
    );
    assert!(err_split < 0.2 * err_sh, "{err_split} vs {err_sh}");
    assert!(points_plus_sh(&map, 0, 2, 0.1).is_err());
    assert!(points_plus_sh(&map, 1, 2, 1.0).is_err());
}

#[test]
fn a_black_map_has_no_point_lights() {
    let map = EnvironmentMap::constant(32, 16, [0.0; 3]).expect("map");
    let lights = median_cut(&map, 4).expect("cut");
    assert_eq!(lights.len(), 4);
    assert!(
        lights
            .iter()
            .all(|l| l.color == [0.0; 3] && l.direction.iter().all(|v| v.is_finite()))
    );
    let split = points_plus_sh(&map, 2, 2, 0.05).expect("split");
    assert!(split.lights.is_empty());
    assert!(
        split
            .remainder
            .as_slice()
            .iter()
            .flatten()
            .all(|v| *v == 0.0)
    );
}
