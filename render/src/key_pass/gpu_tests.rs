//! The GPU key pass against the f64 reference, on the real device (lavapipe on CPU-only
//! hosts). Few and small: lavapipe shares the machine's cores with every other test.
//!
//! Tolerance: every matte and colour byte within one level of the reference. The one exception
//! is the speck clean-up's decision for a pixel whose 3x3 neighbourhood holds a pixel within
//! 1e-4 of the threshold (alpha 0.5): there, f32 and f64 may round to different sides, and
//! the flip is all or nothing. Such pixels are counted, must be rare, and their colour is still
//! checked.

use mrdome_protocol::KeyColor;

use crate::key_pass::KeyPass;
use mrdome_model::chroma_key::online::{self, ClothModel};
use mrdome_model::chroma_key::synth::{self, ClothLook, Content, SynthSpec, Texture};
use mrdome_model::chroma_key::{ClothLevels, KeyParams, Keyer, data, matte};
use mrdome_model::codec::JpegCodec;

const AMBIGUOUS: f64 = 1e-4;

/// Keys `rgba` on the GPU and checks it against the reference; returns how many pixels were
/// excused as ambiguous.
fn assert_gpu_matches_reference(
    pass: &KeyPass,
    keyer: &Keyer,
    rgba: &[u8],
    width: u32,
    height: u32,
) -> usize {
    let mut frame = pass.standalone(width, height, keyer).expect("key targets");
    let mut out = Vec::new();
    pass.key_frame(&mut frame, keyer, rgba, &mut out)
        .expect("GPU key");
    assert_eq!(out.len(), rgba.len());
    let reference = matte::key_frame(keyer, rgba, width, height).expect("reference");
    let (w, h) = (width as usize, height as usize);
    let levels = keyer.levels_for(width, height);
    let raw: Vec<f64> = rgba
        .chunks_exact(4)
        .enumerate()
        .map(|(i, px)| {
            let level = levels.map_or(1.0, |l| l.at((i % w) as u32, (i / w) as u32, width, height));
            let rgb = [px[0], px[1], px[2]].map(|c| f64::from(c) / 255.0);
            matte::pixel_alpha_lit(keyer, rgb, level)
        })
        .collect();
    let near_threshold = |x: usize, y: usize| {
        (y.saturating_sub(1)..=(y + 1).min(h - 1)).any(|ny| {
            (x.saturating_sub(1)..=(x + 1).min(w - 1))
                .any(|nx| (raw[ny * w + nx] - 0.5).abs() < AMBIGUOUS)
        })
    };
    let mut excused = 0;
    for (i, px) in out.chunks_exact(4).enumerate() {
        let expected = matte::to_u8(reference.matte[i]);
        let rgb = reference.despilled[i];
        for c in 0..3 {
            assert!(
                px[c].abs_diff(rgb[c]) <= 1,
                "{width}x{height} pixel {i} channel {c}: GPU {px:?}, reference {rgb:?} (input {:?})",
                &rgba[4 * i..4 * i + 4]
            );
        }
        if px[3].abs_diff(expected) > 1 {
            let (x, y) = (i % w, i / w);
            assert!(
                keyer.params().clean_specks && near_threshold(x, y),
                "{width}x{height} pixel ({x}, {y}): GPU matte {}, reference {expected} (raw {}, input {:?})",
                px[3],
                raw[i],
                &rgba[4 * i..4 * i + 4]
            );
            excused += 1;
        }
    }
    excused
}

/// SplitMix-random bytes with opaque alpha.
fn random_frame(seed: u64, width: u32, height: u32) -> Vec<u8> {
    let mut rng = mrdome_model::rng::SplitMix64::new(seed);
    (0..width * height)
        .flat_map(|_| {
            let v = rng.next_u64();
            [v as u8, (v >> 8) as u8, (v >> 16) as u8, 255]
        })
        .collect()
}

#[test]
fn gpu_key_matches_the_f64_reference_on_real_generated_random_and_tiny_frames() {
    crate::skip_without_gpu!();
    let gpu = crate::test_gpu::gpu();
    let pass = KeyPass::new(gpu).expect("key pipelines");
    let green = Keyer::new(KeyColor::new(0x3a, 0xd2, 0x41), KeyParams::default()).expect("keyer");

    let real = data::greenscreen(&data::shared_data_for_tests()).expect("shared test data");
    let f = &real.frame;
    let excused = assert_gpu_matches_reference(&pass, &green, &f.rgba, f.width, f.height);
    assert!(excused <= 5, "{excused} ambiguous pixels in the real frame");

    // A generated frame of an odd size, for each key colour with and without the clean-up.
    let texture = Texture::from_shared_data(&data::shared_data_for_tests()).expect("texture");
    let mut codec = JpegCodec::new().expect("codec");
    for (i, (_, key)) in synth::KEYS.iter().enumerate() {
        let spec = SynthSpec {
            width: 641,
            height: 359,
            key: *key,
            seed: 40 + i as u64,
            content: Content::Scene,
            look: ClothLook::default(),
        };
        let frame = synth::generate(&spec, &texture, &mut codec).expect("generated frame");
        let params = KeyParams {
            clean_specks: i % 2 == 0,
            ..KeyParams::default()
        };
        let keyer = Keyer::new(*key, params).expect("keyer");
        let excused = assert_gpu_matches_reference(&pass, &keyer, &frame.rgba, 641, 359);
        assert!(excused <= 5, "{key}: {excused} ambiguous pixels");
    }

    // Noise: every kind of pixel, and thresholds crossed everywhere.
    let rgba = random_frame(3, 67, 13);
    let excused = assert_gpu_matches_reference(&pass, &green, &rgba, 67, 13);
    assert!(excused <= 20, "{excused} ambiguous pixels in noise");

    for (w, h) in [(1, 1), (1, 5), (5, 1), (2, 2), (33, 3)] {
        let rgba = random_frame(u64::from(w * 100 + h), w, h);
        assert_gpu_matches_reference(&pass, &green, &rgba, w, h);
    }
}

#[test]
fn gpu_key_measures_the_dark_guard_against_the_cloths_light_as_the_reference_does() {
    crate::skip_without_gpu!();
    let gpu = crate::test_gpu::gpu();
    let pass = KeyPass::new(gpu).expect("key pipelines");
    let texture = Texture::from_shared_data(&data::shared_data_for_tests()).expect("texture");
    let mut codec = JpegCodec::new().expect("codec");
    // Creased cloth, odd sizes (a grid whose cells do not divide the frame), keyed by the
    // online model after its warm-up.
    for (key_index, size) in [(0usize, (641u32, 359u32)), (3, (320, 240))] {
        let first = synth::creased_spec(synth::Split::Tuning, key_index, 7, 0, size);
        let seed = Keyer::new(first.key, KeyParams::default()).expect("keyer");
        let mut model = ClothModel::new(seed);
        let mut last = None;
        for i in 0..online::WARM_UP_FRAMES {
            let spec = synth::creased_spec(synth::Split::Tuning, key_index, 7, u64::from(i), size);
            let frame = synth::generate(&spec, &texture, &mut codec).expect("frame");
            model.learn(&frame.rgba, size.0, size.1).expect("learn");
            last = Some(frame);
        }
        let keyer = *model.keyer();
        assert!(
            keyer.levels_for(size.0, size.1).is_some(),
            "{size:?}: no levels learned"
        );
        let frame = last.expect("frames");
        let excused = assert_gpu_matches_reference(&pass, &keyer, &frame.rgba, size.0, size.1);
        assert!(excused <= 5, "{size:?}: {excused} ambiguous pixels");
    }
    // Noise under a grid of levels from a fifth to twice the key's light: every pixel of a run
    // interpolated between the right pair of cells, grids of one cell and of several.
    let green = Keyer::new(KeyColor::new(0x3a, 0xd2, 0x41), KeyParams::default()).expect("keyer");
    let mut rng = mrdome_model::rng::SplitMix64::new(5);
    for (w, h) in [(67u32, 13u32), (130, 70), (517, 389)] {
        let (columns, rows) = ClothLevels::grid(w, h);
        let values = (0..columns * rows).map(|_| rng.range(0.2, 2.0)).collect();
        let levels = ClothLevels::new(columns, rows, values).expect("levels");
        let keyer = green.with_levels(Some(levels));
        // Cloth at every light, so that the guard's ramp is crossed everywhere.
        let rgba: Vec<u8> = (0..w * h)
            .flat_map(|_| {
                let k = rng.range(0.1, 1.5);
                let px = [0x3a_u8, 0xd2, 0x41].map(|c| {
                    let lit = k * mrdome_model::color::decode_srgb8(c);
                    mrdome_model::color::encode_srgb8(lit.min(1.0))
                });
                [px[0], px[1], px[2], 255]
            })
            .collect();
        let excused = assert_gpu_matches_reference(&pass, &keyer, &rgba, w, h);
        assert_eq!(excused, 0, "{w}x{h}");
    }
}

#[test]
fn gpu_speck_clean_up_flips_exactly_the_reference_specks_across_word_boundaries() {
    crate::skip_without_gpu!();
    let gpu = crate::test_gpu::gpu();
    let pass = KeyPass::new(gpu).expect("key pipelines");
    let key = KeyColor::new(40, 190, 70);
    let params = KeyParams {
        clean_specks: true,
        ..KeyParams::default()
    };
    let keyer = Keyer::new(key, params).expect("keyer");
    // Only pure key and pure grey pixels: alpha is exactly 0 or 1, nothing is ambiguous, so
    // the GPU must flip exactly the pixels the reference flips. Widths straddle the 32-pixel
    // words: 31, 32, 33, 65, 97.
    let mut rng = mrdome_model::rng::SplitMix64::new(11);
    for (w, h) in [(31u32, 9u32), (32, 4), (33, 7), (65, 6), (97, 5)] {
        let rgba: Vec<u8> = (0..w * h)
            .flat_map(|_| {
                if rng.next_f64() < 0.3 {
                    [128, 128, 128, 255]
                } else {
                    [40, 190, 70, 255]
                }
            })
            .collect();
        let reference = matte::key_frame(&keyer, &rgba, w, h).expect("reference");
        assert!(reference.specks_removed > 0, "{w}x{h}: no specks to test");
        let mut frame = pass.standalone(w, h, &keyer).expect("targets");
        let mut out = Vec::new();
        pass.key_frame(&mut frame, &keyer, &rgba, &mut out)
            .expect("GPU key");
        let gpu_matte: Vec<u8> = out.chunks_exact(4).map(|px| px[3]).collect();
        assert_eq!(gpu_matte, reference.matte_u8(), "{w}x{h}");
    }
}
