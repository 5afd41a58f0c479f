//! `mrdome bench key`: matte quality on the generated set and time per frame, for the keyer
//! and for FFmpeg's `chromakey` filter on the same frames.
//!
//! Quality: [`KeyBenchArgs::frames_per_key`] generated 640x480 frames per key colour
//! ([`synth::standard_set`]), keyed by the GPU pass with [`KeyParams::default`], with speck
//! clean-up, and with settings calibrated from a bare-cloth frame of each scene's seed; then
//! FFmpeg swept over similarity, blend and colour range, reporting its best setting for each key
//! colour and the best single setting for all of them. Time: the GPU pass alone (camera frame
//! already on the GPU, as inside the composite), the GPU round trip (upload, pass, readback),
//! the f64 CPU reference (one thread), and FFmpeg with its best overall setting: RGBA in and
//! out of one process over many frames, both as wall time per frame (start-up included) and as
//! the marginal cost of a frame (start-up excluded). Medians, milliseconds.
//!
//! The creased set (`creased`): sessions of creased, unevenly lit cloth in both halves, the
//! tuning half (which settings may be chosen on) and the held-out half (which nothing is tuned
//! on), keyed with the defaults, by the online cloth model after its warm-up, calibrated on
//! bare cloth, and by FFmpeg with the setting best on the tuning half; the frames with clothes
//! near the key's hue in sets of their own (`near key`), and the online model's rows with the
//! fraction of the frames it found ambiguous.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use serde::Serialize;

mod creased;
mod sweep;
mod timing;

use self::sweep::{Case, best, by_iou, by_sad, ffmpeg_sweep};
use crate::key::ffmpeg::{self, Setting};
use mrdome_model::chroma_key::synth::{self, Content, SynthFrame, SynthSpec, Texture};
use mrdome_model::chroma_key::{KeyParams, Keyer, MatteQuality, calibrate, data, matte};
use mrdome_model::codec::JpegCodec;
use mrdome_protocol::KeyColor;
use mrdome_render::Gpu;
use mrdome_render::key_pass::KeyPass;

#[derive(Debug, clap::Args)]
pub struct KeyBenchArgs {
    /// Print one JSON object instead of tables.
    #[arg(long)]
    pub json: bool,
    /// Generated 640x480 frames per key colour for the quality figures.
    #[arg(long, default_value_t = 6)]
    pub frames_per_key: usize,
    /// Sessions of creased cloth per key colour in each half of the creased set (each its
    /// own cloth, 14 frames of which the last 4 are scored).
    #[arg(long, default_value_t = 2)]
    pub creased_sessions: usize,
    /// Timed runs of each GPU measurement (after 5 warm-up runs).
    #[arg(long, default_value_t = 50)]
    pub runs: usize,
    /// The shared data folder (the texture of generated people comes from its greenscreen/).
    #[arg(long, value_name = "DIR", default_value = "../shared/data")]
    pub data: PathBuf,
}

/// Quality of one method on one key colour (or "all").
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct QualityRow {
    /// `generated` (the standard set), `creased (tuning)`, `creased (held out)`, or `real`.
    pub set: String,
    pub method: String,
    pub key: String,
    pub frames: usize,
    pub iou: f64,
    /// The lowest IoU of any frame.
    pub min_iou: f64,
    pub sad_per_kpx: f64,
    pub mse: f64,
    /// FFmpeg's setting, for FFmpeg rows.
    pub setting: Option<Setting>,
    /// The mean fraction of the frames the online model found ambiguous
    /// (`chroma_key::online`), for its rows.
    pub ambiguous: Option<f64>,
}

/// Median time per frame of one method at one size.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TimingRow {
    pub method: String,
    pub width: u32,
    pub height: u32,
    pub median_ms: f64,
    pub includes: &'static str,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct KeyBenchReport {
    pub adapter: String,
    pub ffmpeg: String,
    pub params: KeyParams,
    pub quality: Vec<QualityRow>,
    pub timing: Vec<TimingRow>,
}

pub(super) fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

pub(super) fn median(mut samples: Vec<Duration>) -> Duration {
    samples.sort_unstable();
    samples.get(samples.len() / 2).copied().unwrap_or_default()
}

fn row(method: &str, key: &str, scores: &[MatteQuality], setting: Option<Setting>) -> QualityRow {
    let mean = MatteQuality::mean(scores).unwrap_or(MatteQuality {
        iou: f64::NAN,
        sad_per_kpx: f64::NAN,
        mse: f64::NAN,
    });
    QualityRow {
        set: "generated".to_owned(),
        method: method.to_owned(),
        key: key.to_owned(),
        frames: scores.len(),
        iou: mean.iou,
        min_iou: scores
            .iter()
            .map(|q| q.iou)
            .reduce(f64::min)
            .unwrap_or(f64::NAN),
        sad_per_kpx: mean.sad_per_kpx,
        mse: mean.mse,
        setting,
        ambiguous: None,
    }
}

/// Rows per key colour and for all, of per-frame scores listed in the order of `set`.
fn rows(method: &str, set: &[SynthFrame], scores: &[MatteQuality]) -> Vec<QualityRow> {
    let keys: Vec<KeyColor> = set.iter().map(|f| f.spec.key).collect();
    rows_by_key(method, &keys, scores)
}

/// Rows per key colour and for all, of per-frame scores of frames with key colours `keys`.
fn rows_by_key(method: &str, keys: &[KeyColor], scores: &[MatteQuality]) -> Vec<QualityRow> {
    let mut out: Vec<QualityRow> = synth::KEYS
        .iter()
        .map(|(name, key)| {
            let mine: Vec<MatteQuality> = keys
                .iter()
                .zip(scores)
                .filter(|(k, _)| *k == key)
                .map(|(_, q)| *q)
                .collect();
            row(method, name, &mine, None)
        })
        .collect();
    out.push(row(method, "all", scores, None));
    out
}

/// Keys every frame on the GPU with the keyer `make` returns for it; per-frame scores.
fn gpu_scores(
    pass: &KeyPass,
    set: &[SynthFrame],
    mut make: impl FnMut(&SynthFrame) -> anyhow::Result<Keyer>,
) -> anyhow::Result<Vec<MatteQuality>> {
    let mut out = Vec::new();
    let mut scores = Vec::with_capacity(set.len());
    for f in set {
        let keyer = make(f)?;
        let mut frame = pass.standalone(f.spec.width, f.spec.height, &keyer)?;
        pass.key_frame(&mut frame, &keyer, &f.rgba, &mut out)?;
        scores.push(MatteQuality::of_u8(&matte::alpha_bytes(&out), &f.truth));
    }
    Ok(scores)
}

/// Quality on the real frame, `greenscreen.jpg`, against its reference silhouette: the key
/// colour and settings calibrated from the bare screen left of the person (its first 200
/// columns), the defaults with that colour, and FFmpeg's best setting for that colour.
fn real_frame_rows(pass: &KeyPass, data_dir: &std::path::Path) -> anyhow::Result<Vec<QualityRow>> {
    let real = data::greenscreen(data_dir)?;
    let f = &real.frame;
    let columns = 200.min(f.width as usize);
    let strip: Vec<u8> = f
        .rgba
        .chunks_exact(f.width as usize * 4)
        .flat_map(|row| row[..columns * 4].iter().copied())
        .collect();
    let found = calibrate::calibrate(&strip, columns as u32, f.height, None)?;
    let label = "greenscreen.jpg";
    let mut out: Vec<QualityRow> = Vec::new();
    let one = |keyer: &Keyer| -> anyhow::Result<Vec<MatteQuality>> {
        let mut frame = pass.standalone(f.width, f.height, keyer)?;
        let mut keyed = Vec::new();
        pass.key_frame(&mut frame, keyer, &f.rgba, &mut keyed)?;
        Ok(vec![MatteQuality::of_u8(
            &matte::alpha_bytes(&keyed),
            &real.truth,
        )])
    };
    let defaults = Keyer::new(found.key, KeyParams::default())?;
    out.push(row("mrdome (defaults)", label, &one(&defaults)?, None));
    out.push(row(
        "mrdome (calibrated on bare cloth)",
        label,
        &one(&found.keyer()?)?,
        None,
    ));
    let case = Case {
        key: found.key,
        rgba: &f.rgba,
        truth: &real.truth,
    };
    let sweep = ffmpeg_sweep(&[case], f.width, f.height)?;
    if let Some((setting, scores)) = best(&sweep, |_| true, by_iou) {
        out.push(row("ffmpeg best (IoU)", label, &scores, Some(*setting)));
    }
    for r in &mut out {
        r.set = "real".to_owned();
    }
    Ok(out)
}

/// Runs the benchmark.
///
/// # Errors
/// FFmpeg missing (checked first), no GPU, the shared data missing, or a failing frame.
pub fn measure(args: &KeyBenchArgs) -> anyhow::Result<KeyBenchReport> {
    anyhow::ensure!(
        args.frames_per_key > 0,
        "--frames-per-key must be at least 1"
    );
    anyhow::ensure!(args.runs > 0, "--runs must be at least 1");
    anyhow::ensure!(
        args.creased_sessions > 0,
        "--creased-sessions must be at least 1"
    );
    let ffmpeg_version = ffmpeg::version()?;
    let texture = Texture::from_shared_data(&args.data).with_context(|| {
        format!(
            "the generated frames' texture comes from {}/greenscreen (run from the repository root, or pass --data)",
            args.data.display()
        )
    })?;
    eprintln!("bench key: generating {} frames", 4 * args.frames_per_key);
    let set = synth::standard_set(&texture, args.frames_per_key, 640, 480)?;
    let gpu = Gpu::new_headless()?;
    let pass = KeyPass::new(&gpu)?;
    let defaults = KeyParams::default();

    let mut quality = Vec::new();
    let scores = gpu_scores(&pass, &set, |f| Ok(Keyer::new(f.spec.key, defaults)?))?;
    quality.extend(rows("mrdome (defaults)", &set, &scores));
    let specks = KeyParams {
        clean_specks: true,
        ..defaults
    };
    let scores = gpu_scores(&pass, &set, |f| Ok(Keyer::new(f.spec.key, specks)?))?;
    quality.extend(rows("mrdome (speck clean-up on)", &set, &scores));
    let mut codec = JpegCodec::new()?;
    let scores = gpu_scores(&pass, &set, |f| {
        let spec = SynthSpec {
            content: Content::BareCloth,
            ..f.spec
        };
        let bare = synth::generate(&spec, &texture, &mut codec)?;
        Ok(calibrate::calibrate(&bare.rgba, spec.width, spec.height, None)?.keyer()?)
    })?;
    quality.extend(rows("mrdome (calibrated on bare cloth)", &set, &scores));

    let cases: Vec<Case<'_>> = set
        .iter()
        .map(|f| Case {
            key: f.spec.key,
            rgba: &f.rgba,
            truth: &f.truth,
        })
        .collect();
    let sweep = ffmpeg_sweep(&cases, 640, 480)?;
    for (label, order) in [
        (
            "ffmpeg best per key (IoU)",
            by_iou as fn(&MatteQuality) -> (f64, f64),
        ),
        ("ffmpeg best per key (SAD)", by_sad),
    ] {
        let mut all = Vec::new();
        for (name, key) in synth::KEYS {
            if let Some((setting, scores)) = best(&sweep, |i| set[i].spec.key == key, order) {
                quality.push(row(label, name, &scores, Some(*setting)));
                all.extend(scores);
            }
        }
        quality.push(row(label, "all", &all, None));
    }
    let (overall, _) =
        best(&sweep, |_| true, by_iou).context("the FFmpeg sweep produced nothing")?;
    let overall = *overall;
    let overall_scores = &sweep
        .iter()
        .find(|(s, _)| *s == overall)
        .context("the best setting is in the sweep")?
        .1;
    for mut r in rows("ffmpeg best overall (IoU)", &set, overall_scores) {
        r.setting = Some(overall);
        quality.push(r);
    }

    quality.extend(real_frame_rows(&pass, &args.data)?);
    quality.extend(creased::rows_of(
        &pass,
        &texture,
        args.creased_sessions,
        (640, 480),
        true,
    )?);

    let mut timing = Vec::new();
    for (w, h) in [(640u32, 480u32), (1280, 720)] {
        eprintln!("bench key: timing {w}x{h}");
        timing.extend(timing::time_size(
            &pass, &texture, &mut codec, w, h, &overall, args.runs,
        )?);
    }
    Ok(KeyBenchReport {
        adapter: gpu.adapter_info().name.clone(),
        ffmpeg: ffmpeg_version,
        params: defaults,
        quality,
        timing,
    })
}

impl KeyBenchReport {
    /// The report as aligned text tables.
    pub fn table(&self) -> String {
        let mut text = format!(
            "mrdome bench key\nadapter: {}\nffmpeg: {}\ndefaults: {:?}\n\nmatte quality: generated 640x480 frames per key colour, the real frame, and both halves of the creased set (mean and lowest IoU at alpha 0.5, SAD per 1000 px, MSE)\n{:<20} {:<40} {:<16} {:>6} {:>8} {:>8} {:>8} {:>9}  setting\n",
            self.adapter,
            self.ffmpeg,
            self.params,
            "set",
            "method",
            "key",
            "frames",
            "IoU",
            "min IoU",
            "SAD/kpx",
            "MSE"
        );
        for r in &self.quality {
            let setting = match (r.setting, r.ambiguous) {
                (Some(s), _) => format!(
                    "similarity {} blend {} range {:?}",
                    s.similarity, s.blend, s.range
                ),
                (None, Some(a)) => format!("ambiguous {:.2} %", 100.0 * a),
                (None, None) => String::new(),
            };
            text.push_str(&format!(
                "{:<20} {:<40} {:<16} {:>6} {:>8.4} {:>8.4} {:>8.2} {:>9.5}  {setting}\n",
                r.set, r.method, r.key, r.frames, r.iou, r.min_iou, r.sad_per_kpx, r.mse
            ));
        }
        text.push_str(&format!(
            "\ntime per frame (median ms)\n{:<32} {:>10} {:>10}  includes\n",
            "method", "size", "ms"
        ));
        for t in &self.timing {
            text.push_str(&format!(
                "{:<32} {:>10} {:>10.3}  {}\n",
                t.method,
                format!("{}x{}", t.width, t.height),
                t.median_ms,
                t.includes
            ));
        }
        text
    }
}

/// `mrdome bench key`.
///
/// # Errors
/// As [`measure`], or when stdout cannot be written.
pub fn run(args: &KeyBenchArgs) -> anyhow::Result<()> {
    let report = measure(args)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", report.table());
    }
    Ok(())
}
