//! `mrdome key`: one frame's matte to an 8-bit grey PNG (255 = real), through the same GPU pass
//! and the same defaults ([`KeyParams::default`]) the server uses.
//!
//! The key colour comes from `--key-color`, or from `--calibrate BARE.png` (a frame of the bare
//! cloth), which also estimates the similarity and the dark guard; given both, the colour is
//! kept and only the settings are estimated. `--similarity`, `--softness` and `--clean-specks` override either.
//! `--reference` keys with the f64 CPU reference instead of the GPU. `--json` prints the key
//! colour and settings used, what calibration found, and the time each step took.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use mrdome_protocol::KeyColor;
use serde::Serialize;

use mrdome_model::chroma_key::calibrate::{self, Calibration};
use mrdome_model::chroma_key::data::{self, Frame};
use mrdome_model::chroma_key::{KeyParams, Keyer, matte};
use mrdome_render::Gpu;
use mrdome_render::key_pass::KeyPass;

#[derive(Debug, clap::Args)]
pub struct KeyArgs {
    /// Camera frame to key (PNG or JPEG).
    #[arg(long, value_name = "FRAME.png")]
    pub input: PathBuf,
    /// The cloth's colour in this camera, "#rrggbb" [required unless --calibrate].
    #[arg(long, value_name = "#rrggbb", required_unless_present = "calibrate")]
    pub key_color: Option<KeyColor>,
    /// Where to write the matte: 8-bit grey PNG, 255 = real, 0 = key.
    #[arg(long, value_name = "MATTE.png")]
    pub out: PathBuf,
    /// Chroma distance from the key up to which a pixel is fully key [default: the server's,
    /// or calibrated].
    #[arg(long)]
    pub similarity: Option<f64>,
    /// Width of the ramp from key to real above the similarity [default: the server's].
    #[arg(long)]
    pub softness: Option<f64>,
    /// A frame of the bare cloth (PNG or JPEG) to estimate the key colour and settings from.
    #[arg(long, value_name = "BARE.png")]
    pub calibrate: Option<PathBuf>,
    /// Remove isolated specks from the matte (off in the server's defaults).
    #[arg(long)]
    pub clean_specks: bool,
    /// Key with the f64 CPU reference instead of the GPU pass.
    #[arg(long)]
    pub reference: bool,
    /// Print the settings used and the time taken as JSON.
    #[arg(long)]
    pub json: bool,
}

/// What `--json` prints.
#[derive(Debug, Serialize)]
struct KeyReport {
    input: String,
    out: String,
    width: u32,
    height: u32,
    key_color: KeyColor,
    params: KeyParams,
    calibration: Option<Calibration>,
    path: &'static str,
    adapter: Option<String>,
    /// Fraction of pixels with alpha >= 0.5.
    real_fraction: f64,
    timings_ms: Timings,
}

#[derive(Debug, Default, Serialize)]
struct Timings {
    load: f64,
    calibrate: f64,
    /// Opening the GPU and building the pipelines (none for --reference).
    setup: f64,
    /// Keying: upload, pass and readback on the GPU, or the whole reference.
    key: f64,
    write: f64,
    total: f64,
}

fn ms_since(started: Instant) -> f64 {
    started.elapsed().as_secs_f64() * 1e3
}

/// The matte (255 = real) of `frame`, on the GPU or through the reference.
fn key_matte(
    keyer: &Keyer,
    frame: &Frame,
    reference: bool,
    timings: &mut Timings,
) -> anyhow::Result<(Vec<u8>, Option<String>)> {
    if reference {
        let started = Instant::now();
        let keyed = matte::key_frame(keyer, &frame.rgba, frame.width, frame.height)?;
        timings.key = ms_since(started);
        return Ok((keyed.matte_u8(), None));
    }
    let started = Instant::now();
    let gpu = Gpu::new_headless()?;
    let pass = KeyPass::new(&gpu)?;
    let mut targets = pass.standalone(frame.width, frame.height, keyer)?;
    timings.setup = ms_since(started);
    let started = Instant::now();
    let mut out = Vec::new();
    pass.key_frame(&mut targets, keyer, &frame.rgba, &mut out)?;
    timings.key = ms_since(started);
    Ok((
        matte::alpha_bytes(&out),
        Some(gpu.adapter_info().name.clone()),
    ))
}

fn write_grey(path: &Path, grey: &[u8], width: u32, height: u32) -> anyhow::Result<()> {
    image::save_buffer_with_format(
        path,
        grey,
        width,
        height,
        image::ExtendedColorType::L8,
        image::ImageFormat::Png,
    )
    .with_context(|| format!("writing {}", path.display()))
}

/// Runs `mrdome key`.
///
/// # Errors
/// An unreadable input, a key colour or settings that cannot key, a failed calibration, no
/// GPU (without `--reference`), or an unwritable output.
pub fn run(args: &KeyArgs) -> anyhow::Result<()> {
    let begun = Instant::now();
    let mut timings = Timings::default();
    let started = Instant::now();
    let frame = data::load_frame(&args.input)?;
    timings.load = ms_since(started);

    let started = Instant::now();
    let calibration = match &args.calibrate {
        Some(path) => {
            let bare = data::load_frame(path)?;
            let found = calibrate::calibrate(&bare.rgba, bare.width, bare.height, args.key_color)
                .with_context(|| format!("calibrating from {}", path.display()))?;
            Some(found)
        }
        None => None,
    };
    timings.calibrate = ms_since(started);
    let (key_color, mut params) = match (&calibration, args.key_color) {
        (Some(c), _) => (c.key, c.params),
        (None, Some(key)) => (key, KeyParams::default()),
        (None, None) => anyhow::bail!("give --key-color or --calibrate"),
    };
    if let Some(similarity) = args.similarity {
        params.similarity = similarity;
    }
    if let Some(softness) = args.softness {
        params.softness = softness;
    }
    params.clean_specks |= args.clean_specks;
    let keyer = Keyer::new(key_color, params)?;

    let (matte, adapter) = key_matte(&keyer, &frame, args.reference, &mut timings)?;
    let started = Instant::now();
    write_grey(&args.out, &matte, frame.width, frame.height)?;
    timings.write = ms_since(started);
    timings.total = ms_since(begun);
    let real = matte.iter().filter(|&&a| a >= 128).count();
    if args.json {
        let report = KeyReport {
            input: args.input.display().to_string(),
            out: args.out.display().to_string(),
            width: frame.width,
            height: frame.height,
            key_color,
            params,
            calibration,
            path: if args.reference { "reference" } else { "gpu" },
            adapter,
            real_fraction: real as f64 / matte.len() as f64,
            timings_ms: timings,
        };
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        eprintln!(
            "mrdome key: {} {}x{}, key {key_color}, {:.1} % real, {:.1} ms keying -> {}",
            args.input.display(),
            frame.width,
            frame.height,
            100.0 * real as f64 / matte.len() as f64,
            timings.key,
            args.out.display()
        );
    }
    Ok(())
}
