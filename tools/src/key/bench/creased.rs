//! The creased set's quality rows: sessions of creased, unevenly lit cloth
//! ([`synth::creased_spec`]), each [`SESSION_FRAMES`] frames of one cloth with people coming
//! and going, in the tuning half and the held-out half. Scored from the online model's
//! [`WARM_UP_FRAMES`]-th frame on, on the GPU pass:
//!
//! - the defaults with the generated key colour;
//! - the online cloth model, learning on the CPU from every frame after it is keyed, as the
//!   server learns from a user's frames; each frame keyed with what the frames before taught;
//! - settings calibrated from a bare-cloth frame of the session's cloth;
//! - FFmpeg's `chromakey` with the one setting best (by IoU) on the tuning half's frames, on
//!   both halves: on the held-out half that is a setting chosen elsewhere, as the keyer's own
//!   constants were.

use super::sweep::{Case, best, by_iou, ffmpeg_sweep};
use super::{QualityRow, rows};
use mrdome_model::chroma_key::online::{ClothModel, WARM_UP_FRAMES};
use mrdome_model::chroma_key::synth::{self, Content, Split, SynthFrame, Texture};
use mrdome_model::chroma_key::{KeyParams, Keyer, MatteQuality, calibrate, matte};
use mrdome_model::codec::JpegCodec;
use mrdome_render::key_pass::KeyPass;

/// Frames of one session; the first [`WARM_UP_FRAMES`] are not scored.
pub(super) const SESSION_FRAMES: u64 = 14;

/// The scored frames of one half, with the keyer of each method for each frame.
struct Half {
    frames: Vec<SynthFrame>,
    defaults: Vec<Keyer>,
    learned: Vec<Keyer>,
    calibrated: Vec<Keyer>,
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
                model.learn(&frame.rgba, size.0, size.1)?;
                if i >= u64::from(WARM_UP_FRAMES) {
                    out.frames.push(frame);
                    out.defaults.push(defaults);
                    out.learned.push(keyer);
                    out.calibrated.push(calibrated);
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
            "creased (tuning)",
            half(texture, Split::Tuning, sessions, size)?,
        ),
        (
            "creased (held out)",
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
    for (set, half) in &halves {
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
            for mut r in rows(method, &half.frames, &scores) {
                r.set = (*set).to_owned();
                if method.starts_with("ffmpeg") {
                    r.setting = tuned;
                }
                out.push(r);
            }
        }
    }
    Ok(out)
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
        // Two halves, three methods, four keys and all.
        assert_eq!(rows.len(), 2 * 3 * 5);
        for set in ["creased (tuning)", "creased (held out)"] {
            let all = |method: &str| {
                rows.iter()
                    .find(|r| r.set == set && r.method == method && r.key == "all")
                    .expect("an 'all' row")
            };
            let (defaults, learned) = (
                all("mrdome (defaults)"),
                all("mrdome (online model after 10 frames)"),
            );
            assert_eq!(
                learned.frames,
                4 * (SESSION_FRAMES - u64::from(WARM_UP_FRAMES)) as usize
            );
            assert!(
                learned.min_iou <= learned.iou && learned.iou <= 1.0,
                "{learned:?}"
            );
            assert!(
                learned.iou > defaults.iou,
                "{set}: {learned:?} against {defaults:?}"
            );
        }
    }
}
