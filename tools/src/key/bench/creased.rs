//! The creased set's quality rows: sessions of creased, unevenly lit cloth
//! ([`synth::creased_spec`]), each [`SESSION_FRAMES`] frames of one cloth with people coming
//! and going, in the tuning half and the held-out half. Scored from the online model's
//! [`WARM_UP_FRAMES`]-th frame on, on the GPU pass, the frames with clothes near the key
//! ([`synth::SynthSpec::near_key`]) apart (`near key (...)`), the others as `creased (...)`:
//!
//! - the defaults with the generated key colour;
//! - the online cloth model, learning on the CPU from every frame after it is keyed, as the
//!   server learns from a user's frames; each frame keyed with what the frames before taught;
//! - settings calibrated from a bare-cloth frame of the session's cloth;
//! - FFmpeg's `chromakey` with the one setting best (by IoU) on the tuning half's frames, on
//!   both halves: on the held-out half that is a setting chosen elsewhere, as the keyer's own
//!   constants were.

use super::sweep::{Case, best, by_iou, ffmpeg_sweep};
use super::{QualityRow, rows_by_key};
use mrdome_model::chroma_key::online::{ClothModel, WARM_UP_FRAMES};
use mrdome_model::chroma_key::synth::{self, Content, Split, SynthFrame, Texture};
use mrdome_model::chroma_key::{KeyParams, Keyer, MatteQuality, calibrate, matte};
use mrdome_model::codec::JpegCodec;
use mrdome_protocol::KeyColor;
use mrdome_render::key_pass::KeyPass;

/// Frames of one session; the first [`WARM_UP_FRAMES`] are not scored.
pub(super) const SESSION_FRAMES: u64 = 14;

/// The scored frames of one half, with the keyer of each method for each frame, and the
/// fraction of each the online model found ambiguous.
struct Half {
    frames: Vec<SynthFrame>,
    defaults: Vec<Keyer>,
    learned: Vec<Keyer>,
    calibrated: Vec<Keyer>,
    ambiguous: Vec<Option<f64>>,
}

fn half(
    texture: &Texture,
    split: Split,
    sessions: usize,
    size: (u32, u32),
) -> anyhow::Result<Half> {
    let mut codec = JpegCodec::new()?;
    let mut out = Half {
        frames: Vec::new(),
        defaults: Vec::new(),
        learned: Vec::new(),
        calibrated: Vec::new(),
        ambiguous: Vec::new(),
    };
    for key_index in 0..synth::KEYS.len() {
        for cloth in 0..sessions as u64 {
            eprint!("\rbench key: creased set, {split:?}, key {key_index}, session {cloth}   ");
            let first = synth::creased_spec(split, key_index, cloth, 0, size);
            let defaults = Keyer::new(first.key, KeyParams::default())?;
            let bare = synth::generate(
                &synth::SynthSpec {
                    content: Content::BareCloth,
                    ..first
                },
                texture,
                &mut codec,
            )?;
            let calibrated = calibrate::calibrate(&bare.rgba, size.0, size.1, None)?.keyer()?;
            let mut model = ClothModel::new(defaults);
            for i in 0..SESSION_FRAMES {
                let spec = synth::creased_spec(split, key_index, cloth, i, size);
                let frame = synth::generate(&spec, texture, &mut codec)?;
                let keyer = *model.keyer();
                let (seen, _) = model.learn(&frame.rgba, size.0, size.1)?;
                if i >= u64::from(WARM_UP_FRAMES) {
                    out.frames.push(frame);
                    out.defaults.push(defaults);
                    out.learned.push(keyer);
                    out.calibrated.push(calibrated);
                    out.ambiguous.push(seen.ambiguous);
                }
            }
        }
    }
    eprintln!();
    Ok(out)
}

/// Each frame of `frames` keyed on the GPU by its keyer in `keyers`.
fn scores(
    pass: &KeyPass,
    frames: &[SynthFrame],
    keyers: &[Keyer],
) -> anyhow::Result<Vec<MatteQuality>> {
    let mut out = Vec::new();
    frames
        .iter()
        .zip(keyers)
        .map(|(f, keyer)| {
            let mut targets = pass.standalone(f.spec.width, f.spec.height, keyer)?;
            pass.key_frame(&mut targets, keyer, &f.rgba, &mut out)?;
            Ok(MatteQuality::of_u8(&matte::alpha_bytes(&out), &f.truth))
        })
        .collect()
}

fn cases(frames: &[SynthFrame]) -> Vec<Case<'_>> {
    frames
        .iter()
        .map(|f| Case {
            key: f.spec.key,
            rgba: &f.rgba,
            truth: &f.truth,
        })
        .collect()
}

/// The rows of both halves at `size`, `sessions` sessions per key colour in each; FFmpeg's
/// only with `ffmpeg`.
pub(super) fn rows_of(
    pass: &KeyPass,
    texture: &Texture,
    sessions: usize,
    size: (u32, u32),
    ffmpeg: bool,
) -> anyhow::Result<Vec<QualityRow>> {
    let halves = [
        (
            ["creased (tuning)", "near key (tuning)"],
            half(texture, Split::Tuning, sessions, size)?,
        ),
        (
            ["creased (held out)", "near key (held out)"],
            half(texture, Split::HeldOut, sessions, size)?,
        ),
    ];
    let tuned = if ffmpeg {
        let sweep = ffmpeg_sweep(&cases(&halves[0].1.frames), size.0, size.1)?;
        best(&sweep, |_| true, by_iou).map(|(setting, _)| *setting)
    } else {
        None
    };
    let mut out = Vec::new();
    for (sets, half) in &halves {
        let mut methods = vec![
            (
                "mrdome (defaults)",
                scores(pass, &half.frames, &half.defaults)?,
            ),
            (
                "mrdome (online model after 10 frames)",
                scores(pass, &half.frames, &half.learned)?,
            ),
            (
                "mrdome (calibrated on bare cloth)",
                scores(pass, &half.frames, &half.calibrated)?,
            ),
        ];
        if let Some(setting) = tuned {
            let sweep = ffmpeg_sweep(&cases(&half.frames), size.0, size.1)?;
            if let Some((_, scores)) = sweep.into_iter().find(|(s, _)| *s == setting) {
                methods.push(("ffmpeg best on the tuning half (IoU)", scores));
            }
        }
        for (method, scores) in methods {
            for (set, near_key) in sets.iter().zip([false, true]) {
                let picked: Vec<usize> = (0..half.frames.len())
                    .filter(|&i| half.frames[i].spec.near_key() == near_key)
                    .collect();
                let keys: Vec<KeyColor> = picked.iter().map(|&i| half.frames[i].spec.key).collect();
                let scores: Vec<MatteQuality> = picked.iter().map(|&i| scores[i]).collect();
                let ambiguous: Vec<Option<f64>> =
                    picked.iter().map(|&i| half.ambiguous[i]).collect();
                for mut r in rows_by_key(method, &keys, &scores) {
                    r.set = (*set).to_owned();
                    if method.starts_with("ffmpeg") {
                        r.setting = tuned;
                    }
                    if method.starts_with("mrdome (online") {
                        r.ambiguous = mean_ambiguous(&keys, &ambiguous, &r.key);
                    }
                    out.push(r);
                }
            }
        }
    }
    Ok(out)
}

/// The mean of the measured ambiguous fractions of the frames of key colour `key` (a name of
/// [`synth::KEYS`], or `all`).
fn mean_ambiguous(keys: &[KeyColor], ambiguous: &[Option<f64>], key: &str) -> Option<f64> {
    let wanted = synth::KEYS
        .iter()
        .find(|(name, _)| *name == key)
        .map(|k| k.1);
    let measured: Vec<f64> = keys
        .iter()
        .zip(ambiguous)
        .filter(|(k, _)| wanted.is_none_or(|w| **k == w))
        .filter_map(|(_, a)| *a)
        .collect();
    (!measured.is_empty()).then(|| measured.iter().sum::<f64>() / measured.len() as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use mrdome_model::chroma_key::data;
    use mrdome_render::Gpu;

    #[test]
    fn both_halves_score_every_key_and_method_and_the_model_beats_the_defaults() {
        mrdome_render::skip_without_gpu!();
        let gpu = Gpu::new_headless().expect("GPU");
        let pass = KeyPass::new(&gpu).expect("key pass");
        let texture = Texture::from_shared_data(&data::shared_data_for_tests()).expect("texture");
        let rows = rows_of(&pass, &texture, 1, (320, 240), false).expect("rows");
        // Two halves of two sets, three methods, four keys and all.
        assert_eq!(rows.len(), 2 * 2 * 3 * 5);
        let all = |set: &str, method: &str| {
            rows.iter()
                .find(|r| r.set == set && r.method == method && r.key == "all")
                .expect("an 'all' row")
        };
        let scored = 4 * (SESSION_FRAMES - u64::from(WARM_UP_FRAMES)) as usize;
        for (creased, near_key) in [
            ("creased (tuning)", "near key (tuning)"),
            ("creased (held out)", "near key (held out)"),
        ] {
            let (defaults, learned) = (
                all(creased, "mrdome (defaults)"),
                all(creased, "mrdome (online model after 10 frames)"),
            );
            // One frame in four shows clothes near the key.
            let near = all(near_key, "mrdome (online model after 10 frames)");
            assert_eq!((learned.frames, near.frames), (scored * 3 / 4, scored / 4));
            assert!(
                learned.min_iou <= learned.iou && learned.iou <= 1.0,
                "{learned:?}"
            );
            assert!(
                learned.iou > defaults.iou,
                "{creased}: {learned:?} against {defaults:?}"
            );
            // The model says where it is unsure: far more on the frames with such clothes.
            let (clear, unsure) = (
                learned.ambiguous.expect("measured"),
                near.ambiguous.expect("measured"),
            );
            assert!(clear < 0.01 && unsure > 3.0 * clear, "{clear} and {unsure}");
            assert!(defaults.ambiguous.is_none());
        }
    }
}
