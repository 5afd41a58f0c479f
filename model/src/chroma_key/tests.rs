//! The keyer's acceptance tests on the CPU reference: the generated set and the real frame at
//! IoU 0.98 with one fixed set of defaults, calibration, and the hard cases of issue 4 (all key,
//! no key, clothes near the key, tiny and odd sizes, key colours without chroma). The GPU pass
//! is held to this reference in `gpu_tests`.

use mrdome_protocol::KeyColor;

use super::calibrate::calibrate;
use super::online::{self, ClothModel};
use super::synth::{self, ClothLook, Content, SynthSpec, Texture};
use super::{KeyError, KeyParams, Keyer, MatteQuality, data, key_frame, matte};
use crate::codec::JpegCodec;

/// The key colour of the real frame's screen, as a user would pick it: the per-channel median
/// of the frame's left 200 columns (bare screen), measured once.
const REAL_SCREEN: KeyColor = KeyColor::new(0x3a, 0xd2, 0x41);

fn texture() -> Texture {
    Texture::from_shared_data(&data::shared_data_for_tests()).expect("../shared/data/greenscreen")
}

fn keyer(key: KeyColor) -> Keyer {
    Keyer::new(key, KeyParams::default()).expect("a keyable colour")
}

fn generate(spec: &SynthSpec, texture: &Texture) -> synth::SynthFrame {
    let mut codec = JpegCodec::new().expect("codec");
    synth::generate(spec, texture, &mut codec).expect("generated frame")
}

#[test]
fn generated_set_keys_at_iou_0_98_with_the_default_settings() {
    let set = synth::standard_set(&texture(), 2, 640, 480).expect("generated set");
    let mut scores = Vec::new();
    for frame in &set {
        let keyed = key_frame(&keyer(frame.spec.key), &frame.rgba, 640, 480).expect("key");
        let q = MatteQuality::of(&keyed.matte, &frame.truth);
        // No single frame may be far off either: 0.97 leaves room for one hard pose.
        assert!(q.iou >= 0.97, "{}: {q:?}", frame.spec.key);
        scores.push(q);
    }
    let mean = MatteQuality::mean(&scores).expect("frames");
    assert!(mean.iou >= 0.98, "mean over the set: {mean:?}");
    assert!(mean.sad_per_kpx < 5.0, "mean over the set: {mean:?}");
}

#[test]
fn real_green_screen_frame_keys_at_iou_0_98_against_its_reference_silhouette_and_0_99_learned() {
    let real = data::greenscreen(&data::shared_data_for_tests()).expect("shared test data");
    let f = &real.frame;
    let keyed = key_frame(&keyer(REAL_SCREEN), &f.rgba, f.width, f.height).expect("key");
    let q = MatteQuality::of(&keyed.matte, &real.truth);
    assert!(q.iou >= 0.98, "defaults: {q:?}");

    // Calibrated from the bare screen at the left of the frame: as good, and the same colour.
    let strip: Vec<u8> = f
        .rgba
        .chunks_exact(f.width as usize * 4)
        .flat_map(|row| row[..200 * 4].iter().copied())
        .collect();
    let found = calibrate(&strip, 200, f.height, None).expect("calibration");
    assert_eq!(found.key, REAL_SCREEN);
    let keyed = key_frame(&found.keyer().expect("keyer"), &f.rgba, f.width, f.height).expect("key");
    let q = MatteQuality::of(&keyed.matte, &real.truth);
    assert!(q.iou >= 0.98, "calibrated {found:?}: {q:?}");

    // The online model, seeded by the key colour as a hello gives it and shown the frame 10
    // times, as a still camera would: at least 0.99 (measured 0.9920), and nothing ambiguous
    // on a screen of one flat colour.
    let mut model = ClothModel::new(keyer(REAL_SCREEN));
    for _ in 0..online::WARM_UP_FRAMES {
        model.learn(&f.rgba, f.width, f.height).expect("learn");
    }
    let keyed = key_frame(model.keyer(), &f.rgba, f.width, f.height).expect("key");
    let q = MatteQuality::of(&keyed.matte, &real.truth);
    assert!(q.iou >= 0.99, "online model: {q:?}");
    let (seen, _) = model.learn(&f.rgba, f.width, f.height).expect("learn");
    assert!(seen.ambiguous.expect("measured") < 0.001, "{seen:?}");
}

#[test]
fn calibration_from_bare_cloth_finds_the_key_and_keys_the_scene() {
    let texture = texture();
    let mut scores = Vec::new();
    for (i, (name, key)) in synth::KEYS.iter().enumerate() {
        let spec = SynthSpec {
            width: 320,
            height: 240,
            key: *key,
            seed: 900 + i as u64,
            content: Content::BareCloth,
            look: ClothLook::default(),
        };
        let bare = generate(&spec, &texture);
        assert!(bare.truth.iter().all(|&t| t == 0.0));
        let found = calibrate(&bare.rgba, 320, 240, None).expect("calibration");
        let expected = keyer(*key).key_chroma();
        let got = found.keyer().expect("keyer").key_chroma();
        let moved = (expected[0] - got[0]).hypot(expected[1] - got[1]);
        // The cloth's typical colour, which the hue drift (up to 4 degrees, 0.045 in chroma)
        // moves away from the nominal key a little.
        assert!(moved < 0.05, "{name}: calibrated {} for {key}", found.key);
        assert!(found.params.similarity >= KeyParams::default().similarity);
        assert!(
            found.params.dark > 0.3 && found.params.dark <= 0.65,
            "{found:?}"
        );

        let scene = generate(
            &SynthSpec {
                content: Content::Scene,
                ..spec
            },
            &texture,
        );
        let keyed = key_frame(&found.keyer().expect("keyer"), &scene.rgba, 320, 240).expect("key");
        scores.push(MatteQuality::of(&keyed.matte, &scene.truth));
        // A person in the calibration frame moves the estimate little: medians.
        let with_person = calibrate(&scene.rgba, 320, 240, None).expect("calibration");
        let got = with_person.keyer().expect("keyer").key_chroma();
        assert!(
            (expected[0] - got[0]).hypot(expected[1] - got[1]) < 0.05,
            "{name}"
        );
    }
    let mean = MatteQuality::mean(&scores).expect("frames");
    // Quarter-size frames: the same edges cost twice as much of the area.
    assert!(mean.iou >= 0.97, "{mean:?}");
}

#[test]
fn calibration_refuses_grey_cloth_and_frames_without_light() {
    let grey: Vec<u8> = [120, 120, 124, 255].repeat(64 * 48);
    assert!(matches!(
        calibrate(&grey, 64, 48, None),
        Err(KeyError::NoChroma { .. })
    ));
    let dark: Vec<u8> = [0, 12, 2, 255].repeat(64 * 48);
    assert!(matches!(
        calibrate(&dark, 64, 48, None),
        Err(KeyError::TooFewCalibrationPixels { .. })
    ));
    assert!(matches!(
        calibrate(&dark, 64, 47, None),
        Err(KeyError::FrameLength { .. })
    ));
}

#[test]
fn a_frame_of_nothing_but_cloth_gives_an_empty_matte() {
    let texture = texture();
    for (i, (name, key)) in synth::KEYS.iter().enumerate() {
        let spec = SynthSpec {
            width: 320,
            height: 240,
            key: *key,
            seed: 300 + i as u64,
            content: Content::BareCloth,
            look: ClothLook::default(),
        };
        let bare = generate(&spec, &texture);
        let keyed = key_frame(&keyer(*key), &bare.rgba, 320, 240).expect("key");
        let real = keyed.matte.iter().filter(|&&a| a >= 0.5).count();
        assert_eq!(real, 0, "{name}: {real} pixels of bare cloth called real");
        let mean = keyed.matte.iter().sum::<f64>() / keyed.matte.len() as f64;
        assert!(mean < 0.005, "{name}: mean alpha {mean}");
    }
}

#[test]
fn a_frame_without_any_key_colour_gives_a_full_matte() {
    // The real person's texture over the whole frame: clothes, skin and hair, and no cloth.
    let texture = texture();
    let (tw, th) = texture.size();
    let (w, h) = (tw as u32, th as u32);
    let mut rgba = Vec::new();
    for y in 0..h {
        for x in 0..w {
            let rgb = texture.sample(f64::from(x) + 0.5, f64::from(y) + 0.5);
            rgba.extend(rgb.map(crate::color::encode_srgb8));
            rgba.push(255);
        }
    }
    // Magenta and blue appear nowhere on a person; the real frame's own green screen colour
    // is absent too, since the texture is the person's interior.
    for key in [synth::KEYS[1].1, synth::KEYS[2].1, REAL_SCREEN] {
        let keyed = key_frame(&keyer(key), &rgba, w, h).expect("key");
        let real = keyed.matte.iter().filter(|&&a| a >= 0.5).count();
        assert!(
            real as f64 >= 0.995 * keyed.matte.len() as f64,
            "{key}: only {real} of {} real",
            keyed.matte.len()
        );
    }
}

#[test]
fn clothes_near_the_key_degrade_the_matte_without_inverting_or_filling_it() {
    // A person dressed in the key's hue turned 30 degrees at 80 % of its saturation (amber
    // under an orange key, yellow-green under a green one). Measured IoU: green 0.918, blue
    // 0.979, magenta 0.887, orange 0.818.
    let texture = texture();
    for (name, key) in synth::KEYS {
        let spec = SynthSpec {
            width: 640,
            height: 480,
            key,
            seed: 77,
            content: Content::NearKeyPerson { hue_degrees: 30.0 },
            look: ClothLook::default(),
        };
        let frame = generate(&spec, &texture);
        let keyed = key_frame(&keyer(key), &frame.rgba, 640, 480).expect("key");
        let q = MatteQuality::of(&keyed.matte, &frame.truth);
        let cloth = frame.truth.iter().filter(|&&t| t < 0.5).count();
        let cloth_called_real = keyed
            .matte
            .iter()
            .zip(&frame.truth)
            .filter(|(a, t)| **a >= 0.5 && **t < 0.5)
            .count();
        assert!(
            (cloth_called_real as f64) < 0.001 * cloth as f64,
            "{name}: the matte spills into the cloth"
        );
        assert!(q.iou > 0.6, "{name}: {q:?}");
    }
    // Closer still (15 degrees), the person is lost to the key, but the frame does not fill.
    let frame = generate(
        &SynthSpec {
            width: 320,
            height: 240,
            key: synth::KEYS[0].1,
            seed: 78,
            content: Content::NearKeyPerson { hue_degrees: 15.0 },
            look: ClothLook::default(),
        },
        &texture,
    );
    let keyed = key_frame(&keyer(synth::KEYS[0].1), &frame.rgba, 320, 240).expect("key");
    let real = keyed.matte.iter().filter(|&&a| a >= 0.5).count();
    let person = frame.truth.iter().filter(|&&t| t >= 0.5).count();
    assert!(
        real <= person,
        "{real} real pixels for a {person}-pixel person"
    );
}

#[test]
fn black_white_and_every_colour_give_a_finite_matte_and_colour() {
    for key in synth::KEYS.map(|(_, k)| k).into_iter().chain([REAL_SCREEN]) {
        let k = keyer(key);
        for px in [[0u8; 4], [255; 4]] {
            let frame = px.repeat(9);
            let keyed = key_frame(&k, &frame, 3, 3).expect("key");
            assert!(
                keyed.matte.iter().all(|&a| a == 1.0),
                "{key}: {px:?} must be real"
            );
        }
        // Every fifth level of every channel: alpha and despilled colour in range, never NaN.
        for r in (0..=255u8).step_by(5) {
            for g in (0..=255u8).step_by(5) {
                for b in (0..=255u8).step_by(5) {
                    let rgb = [r, g, b].map(|c| f64::from(c) / 255.0);
                    let a = matte::pixel_alpha(&k, rgb);
                    assert!((0.0..=1.0).contains(&a), "{key}: {rgb:?} -> {a}");
                    let d = matte::despill(&k, rgb);
                    assert!(
                        d.iter().all(|c| (0.0..=1.0).contains(c)),
                        "{key}: {rgb:?} -> {d:?}"
                    );
                }
            }
        }
    }
}

#[test]
fn tiny_and_odd_frames_key_like_any_other() {
    let k = keyer(synth::KEYS[0].1);
    let key_px = [50, 190, 80, 255];
    let grey_px = [128, 128, 128, 255];
    assert_eq!(key_frame(&k, &key_px, 1, 1).expect("1x1").matte, [0.0]);
    assert_eq!(key_frame(&k, &grey_px, 1, 1).expect("1x1").matte, [1.0]);
    // Strips never lose a pixel to the speck clean-up, which needs two rows and two columns.
    let strip = [grey_px, key_px, grey_px].concat();
    assert_eq!(
        key_frame(&k, &strip, 3, 1).expect("3x1").matte,
        [1.0, 0.0, 1.0]
    );
    assert_eq!(
        key_frame(&k, &strip, 1, 3).expect("1x3").matte,
        [1.0, 0.0, 1.0]
    );
    let frame = generate(
        &SynthSpec {
            width: 641,
            height: 359,
            key: synth::KEYS[3].1,
            seed: 5,
            content: Content::Scene,
            look: ClothLook::default(),
        },
        &texture(),
    );
    let keyed = key_frame(&keyer(synth::KEYS[3].1), &frame.rgba, 641, 359).expect("key");
    assert_eq!(keyed.matte.len(), 641 * 359);
    let q = MatteQuality::of(&keyed.matte, &frame.truth);
    assert!(q.iou >= 0.97, "641x359: {q:?}");
    assert!(matches!(
        key_frame(&k, &[], 0, 0),
        Err(KeyError::EmptyFrame { .. })
    ));
    assert!(matches!(
        key_frame(&k, &key_px, 2, 1),
        Err(KeyError::FrameLength { .. })
    ));
}

#[test]
fn key_colours_without_chroma_are_refused_through_every_entry_point() {
    for grey in ["#000000", "#ffffff", "#808080", "#7f8081"] {
        let color: KeyColor = grey.parse().expect("hex colour");
        let err = Keyer::new(color, KeyParams::default()).expect_err("refused");
        assert!(matches!(err, KeyError::NoChroma { .. }), "{grey}: {err}");
        assert!(err.to_string().contains(grey), "{err}");
    }
}

/// A frame's score by the online model and by the defaults, and whether it shows clothes near
/// the key.
struct Scored {
    learned: MatteQuality,
    fixed: MatteQuality,
    near_key: bool,
}

/// One session of the creased set: `frames` frames of one cloth, keyed by the online model
/// (learning from each frame after keying it, as the server does), and the same frames keyed
/// with the defaults; both scored from the model's `WARM_UP_FRAMES`-th frame on.
fn creased_session(
    texture: &Texture,
    split: synth::Split,
    key_index: usize,
    frames: u64,
    size: (u32, u32),
) -> Vec<Scored> {
    let mut codec = JpegCodec::new().expect("codec");
    let defaults = keyer(synth::KEYS[key_index].1);
    let mut model = ClothModel::new(defaults);
    let mut out = Vec::new();
    for i in 0..frames {
        let spec = synth::creased_spec(split, key_index, 0, i, size);
        let frame = synth::generate(&spec, texture, &mut codec).expect("frame");
        if i >= u64::from(online::WARM_UP_FRAMES) {
            let score = |k: &Keyer| {
                let keyed = key_frame(k, &frame.rgba, size.0, size.1).expect("key");
                MatteQuality::of(&keyed.matte, &frame.truth)
            };
            out.push(Scored {
                learned: score(model.keyer()),
                fixed: score(&defaults),
                near_key: spec.near_key(),
            });
        }
        model.learn(&frame.rgba, size.0, size.1).expect("learn");
    }
    out
}

#[test]
fn the_online_model_keys_creased_cloth_better_than_the_defaults_on_both_halves() {
    // Four scored frames of each session: people moving in the exposure (two), a person in
    // dark clothes, and one in clothes near the key's hue, scored apart.
    let texture = texture();
    for split in [synth::Split::Tuning, synth::Split::HeldOut] {
        let mut scored = Vec::new();
        for key_index in 0..synth::KEYS.len() {
            // An odd size for half the sessions: a grid whose cells do not divide the frame.
            let size = if key_index % 2 == 0 {
                (320, 240)
            } else {
                (323, 241)
            };
            scored.extend(creased_session(&texture, split, key_index, 14, size));
        }
        let report = |near_key: bool| {
            let of = |pick: fn(&Scored) -> MatteQuality| -> Vec<MatteQuality> {
                scored
                    .iter()
                    .filter(|s| s.near_key == near_key)
                    .map(pick)
                    .collect()
            };
            let (learned, fixed) = (of(|s| s.learned), of(|s| s.fixed));
            let min = learned.iter().map(|q| q.iou).fold(1.0, f64::min);
            let mean = |q: &[MatteQuality]| MatteQuality::mean(q).expect("frames").iou;
            (mean(&learned), min, mean(&fixed))
        };
        // Measured on the tuning half: 0.925 (lowest 0.821, a person blurred over 11 px)
        // against the defaults' 0.915; with clothes near the key 0.689 against 0.675.
        let (mean, min, defaults) = report(false);
        assert!(
            mean >= 0.9 && min >= 0.8,
            "{split:?}: mean {mean}, lowest {min}"
        );
        assert!(
            mean >= defaults + 0.005,
            "{split:?}: {mean} against the defaults' {defaults}"
        );
        let (near, _, near_defaults) = report(true);
        assert!(
            near >= near_defaults,
            "{split:?}, clothes near the key: {near} against the defaults' {near_defaults}"
        );
    }
}

/// Frame `i` of a session of one creased cloth (tuning half, green) whose light is scaled
/// by `exposure`, and its content.
fn lit_frame(
    texture: &Texture,
    codec: &mut JpegCodec,
    i: u64,
    exposure: f64,
    content: Content,
) -> synth::SynthFrame {
    let mut spec = synth::creased_spec(synth::Split::Tuning, 0, 1, i, (320, 240));
    spec.look.exposure = exposure;
    spec.content = content;
    synth::generate(&spec, texture, codec).expect("frame")
}

#[test]
fn the_online_model_follows_a_30_percent_change_of_light_within_2_s_of_frames() {
    let texture = texture();
    let mut codec = JpegCodec::new().expect("codec");
    let seed = keyer(synth::KEYS[0].1);
    let (mut model, mut dimmed_from_the_start) = (ClothModel::new(seed), ClothModel::new(seed));
    for i in 0..u64::from(online::WARM_UP_FRAMES) {
        let bright = lit_frame(&texture, &mut codec, i, 1.0, Content::Scene);
        model.learn(&bright.rgba, 320, 240).expect("learn");
        let dim = lit_frame(&texture, &mut codec, i, 0.7, Content::Scene);
        dimmed_from_the_start
            .learn(&dim.rgba, 320, 240)
            .expect("learn");
    }
    // The lamp dims by 30 %: 30 frames, 2 s at 15 fps.
    for i in 10..40 {
        let dim = lit_frame(&texture, &mut codec, i, 0.7, Content::Scene);
        model.learn(&dim.rgba, 320, 240).expect("learn");
    }
    let (a, b) = (model.keyer(), dimmed_from_the_start.keyer());
    let moved = (0..3)
        .map(|c| a.color().0[c].abs_diff(b.color().0[c]))
        .max();
    assert!(moved <= Some(3), "{} against {}", a.color(), b.color());
    let next = lit_frame(&texture, &mut codec, 40, 0.7, Content::Scene);
    let score = |k: &Keyer| {
        MatteQuality::of(
            &key_frame(k, &next.rgba, 320, 240).expect("key").matte,
            &next.truth,
        )
        .iou
    };
    assert!(
        (score(a) - score(b)).abs() <= 0.01,
        "{} against {}",
        score(a),
        score(b)
    );
}

#[test]
fn a_person_standing_still_for_60_s_of_frames_does_not_drift_the_model() {
    let texture = texture();
    let mut codec = JpegCodec::new().expect("codec");
    let seed = keyer(synth::KEYS[0].1);
    // Clothes 30 degrees from the key's hue, and dark clothes: what the model must not learn.
    for content in [
        Content::NearKeyPerson { hue_degrees: 30.0 },
        Content::DarkPerson,
    ] {
        let mut model = ClothModel::new(seed);
        let still = lit_frame(&texture, &mut codec, 3, 1.0, content);
        let iou = |model: &ClothModel| {
            MatteQuality::of(
                &key_frame(model.keyer(), &still.rgba, 320, 240)
                    .expect("key")
                    .matte,
                &still.truth,
            )
            .iou
        };
        // People come and go in front of the cloth; then one stands still.
        for i in 0..u64::from(online::WARM_UP_FRAMES) {
            let moving = lit_frame(&texture, &mut codec, 100 + i, 1.0, Content::Scene);
            model.learn(&moving.rgba, 320, 240).expect("learn");
        }
        let settled = iou(&model);
        // 60 s at 15 fps.
        for _ in 0..900 {
            model.learn(&still.rgba, 320, 240).expect("learn");
        }
        let after = iou(&model);
        assert!(
            (after - settled).abs() <= 0.01,
            "{content:?}: {settled} then {after}"
        );
    }
}

#[test]
fn clothes_that_match_the_light_are_reported_as_ambiguous_and_people_in_others_are_not() {
    // Creased cloth of every key colour, one session of each half: 6 frames for the model,
    // then its frames without clothes near the key, under 1 % ambiguous (measured: at most
    // 0.29 % on the tuning half, 0.38 % on the held-out); and one person dressed 20 or 15
    // degrees from the key's hue, whom the key loses in part or whole (where it lost a third or
    // more, at least 0.79 of the loss read ambiguous on the tuning half, 0.56 on the held-out).
    let texture = texture();
    let mut codec = JpegCodec::new().expect("codec");
    let size = (320, 240);
    for split in [synth::Split::Tuning, synth::Split::HeldOut] {
        for (k, (name, key)) in synth::KEYS.iter().enumerate() {
            let mut model = ClothModel::new(keyer(*key));
            for i in 0..10 {
                let spec = synth::creased_spec(split, k, 0, i, size);
                let frame = synth::generate(&spec, &texture, &mut codec).expect("frame");
                let (seen, _) = model.learn(&frame.rgba, size.0, size.1).expect("learn");
                if i >= 6 && !spec.near_key() {
                    let ambiguous = seen.ambiguous.expect("the spread is known");
                    assert!(ambiguous < 0.01, "{split:?} {name} {i}: {ambiguous}");
                }
            }
            for hue in [-20.0, 15.0] {
                // An odd frame: the person stands still in the exposure.
                let mut spec = synth::creased_spec(split, k, 0, 31, size);
                spec.content = Content::NearKeyPerson { hue_degrees: hue };
                let frame = synth::generate(&spec, &texture, &mut codec).expect("frame");
                let spread = model.known_spread();
                let seen = online::observe(model.keyer(), spread, &frame.rgba, size.0, size.1)
                    .expect("observe");
                let matte = key_frame(model.keyer(), &frame.rgba, size.0, size.1)
                    .expect("key")
                    .matte;
                let pixels = frame.truth.len() as f64;
                let lost = matte
                    .iter()
                    .zip(&frame.truth)
                    .filter(|(a, t)| **a < 0.5 && **t >= 0.5)
                    .count() as f64
                    / pixels;
                let person = frame.truth.iter().filter(|&&t| t >= 0.5).count() as f64 / pixels;
                let ambiguous = seen.ambiguous.expect("the spread is known");
                // Where the matte lost a third of the person or more, at least half of what it
                // lost; never much more than the person (the mixed pixels of their outline, and
                // JPEG's chroma, which reaches a pixel or two beyond it, are the key's colour
                // and the person's mixed).
                let context = format!("{split:?} {name} {hue}: {ambiguous} for {lost} lost");
                if lost > person / 3.0 {
                    assert!(ambiguous >= 0.5 * lost, "{context}");
                }
                assert!(ambiguous <= 1.2 * person + 0.005, "{context} of {person}");
            }
        }
    }
}

#[test]
fn motion_blur_smears_the_outline_and_keeps_the_area() {
    let texture = texture();
    let mut codec = JpegCodec::new().expect("codec");
    let mut spec = synth::creased_spec(synth::Split::Tuning, 0, 0, 2, (320, 240));
    let blur = spec.look.motion_blur.expect("even frames are blurred");
    assert!((2.0..=12.0).contains(&blur.length), "{blur:?}");
    let blurred = synth::generate(&spec, &texture, &mut codec).expect("frame");
    spec.look.motion_blur = None;
    let sharp = synth::generate(&spec, &texture, &mut codec).expect("frame");
    let area = |t: &[f64]| t.iter().sum::<f64>();
    let partial = |t: &[f64]| t.iter().filter(|&&c| c > 0.01 && c < 0.99).count();
    // The people are moved about their mid-exposure place, so their area is the same to the
    // little the frame's edges cut; their outline is wider by about the blur's length.
    let (a, b) = (area(&blurred.truth), area(&sharp.truth));
    assert!((a - b).abs() < 0.01 * b, "{a} against {b}");
    assert!(
        partial(&blurred.truth) > 2 * partial(&sharp.truth),
        "{} against {}",
        partial(&blurred.truth),
        partial(&sharp.truth)
    );
    // Tables stand still, and frames that are not blurred are as before.
    assert!(
        synth::creased_spec(synth::Split::Tuning, 0, 0, 3, (320, 240))
            .look
            .motion_blur
            .is_none()
    );
}
