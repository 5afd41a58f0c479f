//! The benchmark's time per frame: the GPU pass alone (with the frame-wide dark guard, and
//! with the cloth's light across the frame as the online model learns it) and with its
//! transfers, the online model learning one frame on the CPU, the f64 CPU reference, and
//! FFmpeg's `chromakey` with its best overall setting, in interleaved rounds so that every
//! method sees the same load from whatever else shares the machine.

use std::time::{Duration, Instant};

use super::{TimingRow, median, ms};
use crate::key::ffmpeg::{self, Setting};
use mrdome_model::chroma_key::online::ClothModel;
use mrdome_model::chroma_key::synth::{self, ClothLook, Content, SynthFrame, SynthSpec, Texture};
use mrdome_model::chroma_key::{KeyParams, Keyer, matte};
use mrdome_model::codec::JpegCodec;
use mrdome_render::key_pass::KeyPass;

/// Frames of one FFmpeg timing run, and of the short run whose time is subtracted.
const FFMPEG_LONG: usize = 100;
const FFMPEG_SHORT: usize = 12;
/// Timing rounds: each measures every method once, so all of them see the same load.
const ROUNDS: usize = 3;

/// Times every method at one size on four generated frames (one per key colour), in
/// [`ROUNDS`] interleaved rounds.
pub(super) fn time_size(
    pass: &KeyPass,
    texture: &Texture,
    codec: &mut JpegCodec,
    w: u32,
    h: u32,
    ffmpeg_setting: &Setting,
    runs: usize,
) -> anyhow::Result<Vec<TimingRow>> {
    let defaults = KeyParams::default();
    let frames: Vec<SynthFrame> = synth::KEYS
        .iter()
        .enumerate()
        .map(|(i, (_, key))| {
            let spec = SynthSpec {
                width: w,
                height: h,
                key: *key,
                seed: 0x7469_6d65 + i as u64,
                content: Content::Scene,
                look: ClothLook::default(),
            };
            synth::generate(&spec, texture, codec)
        })
        .collect::<Result<_, _>>()?;
    let keyers: Vec<Keyer> = frames
        .iter()
        .map(|f| Keyer::new(f.spec.key, defaults))
        .collect::<Result<_, _>>()?;
    // Each frame's keyer as the online model has it after learning from the frame: the cloth's
    // light across the frame, which the pass interpolates per pixel.
    let models: Vec<ClothModel> = frames
        .iter()
        .zip(&keyers)
        .map(|(f, k)| {
            let mut model = ClothModel::new(*k);
            model.learn(&f.rgba, w, h).map(|_| model)
        })
        .collect::<Result<_, _>>()?;
    let lit: Vec<Keyer> = models.iter().map(|m| *m.keyer()).collect();
    anyhow::ensure!(
        lit.iter().all(|k| k.levels_for(w, h).is_some()),
        "the online model learned no light from the {w}x{h} timing frames"
    );
    let inputs: Vec<&[u8]> = frames.iter().map(|f| f.rgba.as_slice()).collect();
    let mut standalone = pass.standalone(w, h, &keyers[0])?;
    let mut out = Vec::new();
    // Warm-up: the driver compiles the pipelines on their first dispatch.
    for (f, k) in frames.iter().zip(&keyers) {
        pass.key_frame(&mut standalone, k, &f.rgba, &mut out)?;
    }
    let (mut resident, mut round_trip, mut cpu) = (Vec::new(), Vec::new(), Vec::new());
    let (mut resident_lit, mut learning) = (Vec::new(), Vec::new());
    let (mut ffmpeg_wall, mut ffmpeg_marginal) = (Vec::new(), Vec::new());
    for _ in 0..ROUNDS {
        for i in 0..runs {
            let k = i % frames.len();
            let t = pass.key_frame(&mut standalone, &keyers[k], &frames[k].rgba, &mut out)?;
            round_trip.push(t.total());
            resident.push(pass.rekey(&mut standalone, &keyers[k])?);
            resident_lit.push(pass.rekey(&mut standalone, &lit[k])?);
        }
        for (f, m) in frames.iter().zip(&models) {
            let mut model = m.clone();
            let started = Instant::now();
            model.learn(&f.rgba, w, h)?;
            learning.push(started.elapsed());
        }
        for (f, k) in frames.iter().zip(&keyers) {
            let started = Instant::now();
            matte::key_frame(k, &f.rgba, w, h)?;
            cpu.push(started.elapsed());
        }
        // FFmpeg keys every frame with the first frame's key colour: its cost per pixel does
        // not depend on the colour.
        let key = frames[0].spec.key;
        let long = ffmpeg::time(
            &inputs,
            w,
            h,
            key,
            ffmpeg_setting,
            FFMPEG_LONG / inputs.len(),
        )?;
        let short = ffmpeg::time(
            &inputs,
            w,
            h,
            key,
            ffmpeg_setting,
            FFMPEG_SHORT / inputs.len(),
        )?;
        ffmpeg_wall.push(long / FFMPEG_LONG as u32);
        ffmpeg_marginal.push(long.saturating_sub(short) / (FFMPEG_LONG - FFMPEG_SHORT) as u32);
    }
    let row = |method: &str, samples: Vec<Duration>, includes| TimingRow {
        method: method.to_owned(),
        width: w,
        height: h,
        median_ms: ms(median(samples)),
        includes,
    };
    Ok(vec![
        row(
            "mrdome GPU pass",
            resident,
            "the pass on a frame already on the GPU (as in the composite): record, submit, wait",
        ),
        row(
            "mrdome GPU pass, cloth's light",
            resident_lit,
            "as above, the dark guard against the cloth's light the online model learned",
        ),
        row(
            "mrdome online model, learn",
            learning,
            "one frame observed and folded into the model, the CPU, one thread",
        ),
        row(
            "mrdome GPU round trip",
            round_trip,
            "queue the upload, the pass, copy out, map, copy to the CPU",
        ),
        row("mrdome f64 reference", cpu, "the CPU reference, one thread"),
        row(
            "ffmpeg chromakey",
            ffmpeg_wall,
            "one process over 100 frames / 100: start-up, pipes, RGBA to YUVA 4:4:4, key, back to RGBA",
        ),
        row(
            "ffmpeg chromakey, marginal",
            ffmpeg_marginal,
            "(time of 100 frames - time of 12) / 88: as above, start-up excluded",
        ),
    ])
}
