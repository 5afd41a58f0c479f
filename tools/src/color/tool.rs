//! `mrdome color-transfer`: the colour transfer and composite of one video frame and one
//! render, offline, through the server's GPU passes or (`--reference`) the f64 reference.
//!
//! The video is a PNG or JPEG camera frame. The render is an RGBA PNG whose RGB is the
//! rendered colour (sRGB-encoded, decoded to linear light on load) and whose alpha is the
//! coverage; both paths get exactly the same linear values. The output is the composite.
//! `--json` prints the statistics of both images, the target statistics per channel and the
//! time taken, so the two paths can be compared number by number.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use mrdome_protocol::{ColorTransferMode, ColorTransferSettings, MAX_STATS_STRIDE};
use serde::Serialize;

use mrdome_model::codec;
use mrdome_model::color::decode_srgb8;
use mrdome_model::color_transfer::{ChannelStats, Frame, RegionInputs, composite};
use mrdome_model::scene::Scene;
use mrdome_render::{Gpu, Renderer, TransferRequest, as_stored};

#[derive(Debug, clap::Args)]
pub struct ColorTransferArgs {
    /// The camera frame (PNG or JPEG).
    #[arg(long, value_name = "V.png")]
    pub video: PathBuf,
    /// The render: RGBA PNG, sRGB colour, alpha = coverage.
    #[arg(long, value_name = "R.png")]
    pub render: PathBuf,
    /// Where to write the composite (PNG).
    #[arg(long, value_name = "OUT.png")]
    pub out: PathBuf,
    /// k in [0, 1]: how far the variance moves toward the reference's.
    #[arg(long, value_name = "K", default_value_t = mrdome_protocol::DEFAULT_VARIANCE_BLEND)]
    pub variance_blend: f32,
    /// m in [0, 1]: how far the mean moves toward the reference's.
    #[arg(long, value_name = "M", default_value_t = mrdome_protocol::DEFAULT_MEAN_BLEND)]
    pub mean_blend: f32,
    /// Statistics use every S-th pixel in x and y.
    #[arg(long, value_name = "S", default_value_t = 1)]
    pub stride: u32,
    /// Move the video toward the render's statistics instead of the render toward the video's.
    #[arg(long)]
    pub reverse: bool,
    /// Use the f64 CPU reference instead of the GPU.
    #[arg(long)]
    pub reference: bool,
    /// Print the statistics and timing as one JSON object.
    #[arg(long)]
    pub json: bool,
}

impl ColorTransferArgs {
    fn settings(&self) -> anyhow::Result<ColorTransferSettings> {
        let settings = ColorTransferSettings {
            enabled: true,
            variance_blend: self.variance_blend,
            mean_blend: self.mean_blend,
            stride: self.stride,
            smoothing_half_life_s: 0.0,
            mode: if self.reverse {
                ColorTransferMode::VideoToRender
            } else {
                ColorTransferMode::RenderToVideo
            },
            // A photograph has no phantoms or people: every pixel is the room, however few.
            reference: mrdome_protocol::ReferenceSettings {
                region: mrdome_protocol::ReferenceRegion::Room,
                min_pixels: 1,
                ..Default::default()
            },
            per_object: false,
        };
        if let Err(e) = settings.validate() {
            bail!(
                "{} (--variance-blend and --mean-blend take [0, 1], --stride 1..={MAX_STATS_STRIDE})",
                e.message()
            );
        }
        Ok(settings)
    }
}

/// Target mean and variance per l-alpha-beta channel.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Target {
    pub mean: [f64; 3],
    pub variance: [f64; 3],
}

/// What `--json` prints.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ToolReport {
    /// `"gpu"` or `"reference"`.
    pub path: &'static str,
    pub device: String,
    pub width: u32,
    pub height: u32,
    pub settings: ColorTransferSettings,
    pub video: ChannelStats,
    pub render: ChannelStats,
    /// `None` when either image had no samples (nothing to match: the frame is the plain
    /// composite).
    pub target: Option<Target>,
    /// The transfer and composite (GPU: one frame through the renderer, the device's first, so
    /// with its first-use costs; reference: the f64 computation), not the file I/O.
    pub time_ms: f64,
}

/// Loads the render PNG as linear RGB with coverage.
fn load_render(path: &Path) -> anyhow::Result<(Vec<[f32; 4]>, u32, u32)> {
    let (rgba, w, h) = codec::load_image_rgba(path)?;
    let linear = rgba
        .chunks_exact(4)
        .map(|px| {
            let c = |i: usize| decode_srgb8(px[i]) as f32;
            [c(0), c(1), c(2), f32::from(px[3]) / 255.0]
        })
        .collect();
    Ok((linear, w, h))
}

/// Runs the transfer as `args` say, writes the composite, and returns the report.
///
/// # Errors
/// Unreadable inputs, images of different sizes, out-of-range knobs, no GPU.
pub fn transfer(args: &ColorTransferArgs) -> anyhow::Result<ToolReport> {
    let settings = args.settings()?;
    let (video, w, h) = codec::load_image_rgba(&args.video)
        .with_context(|| format!("reading the video {}", args.video.display()))?;
    let (render, rw, rh) = load_render(&args.render)
        .with_context(|| format!("reading the render {}", args.render.display()))?;
    if (rw, rh) != (w, h) {
        bail!("the video is {w}x{h} but the render is {rw}x{rh}");
    }
    let (rgba, report) = if args.reference {
        // Exactly the values the GPU path stores in its f16 render texture.
        let wide: Vec<[f64; 4]> = render
            .iter()
            .map(|px| px.map(|c| f64::from(as_stored(c))))
            .collect();
        let frame = Frame {
            width: w,
            height: h,
            video_srgb: &video,
            render_linear: &wide,
            keyed: None,
            region: RegionInputs::NONE,
            objects: None,
            nearer: None,
        };
        let started = Instant::now();
        let result = composite(&frame, &settings, None);
        let time_ms = started.elapsed().as_secs_f64() * 1e3;
        let report = ToolReport {
            path: "reference",
            device: "f64 CPU".into(),
            width: w,
            height: h,
            settings,
            video: result.video,
            render: result.render,
            target: result.transfer.map(|t| Target {
                mean: t.target_mean,
                variance: t.target_variance,
            }),
            time_ms,
        };
        (result.rgba, report)
    } else {
        let gpu = Gpu::new_headless()?;
        let scene = Scene::from_json_str(r#"{"name": "color-transfer"}"#, Path::new("."))?;
        let mut renderer = Renderer::new(&gpu, &scene)?;
        let mut targets = renderer.composite_targets(w, h)?;
        let mut rgba = Vec::new();
        let request = TransferRequest::from_settings(&settings);
        let frame = renderer.composite(&mut targets, &video, &render, &request, &mut rgba)?;
        // No render pixel at all: no statistics ran, and none are reported.
        let stats = frame.transfer.unwrap_or_default();
        let report = ToolReport {
            path: "gpu",
            device: gpu.adapter_info().name.clone(),
            width: w,
            height: h,
            settings,
            video: stats.video,
            render: stats.render,
            target: stats.applied.then_some(Target {
                mean: stats.target_mean,
                variance: stats.target_variance,
            }),
            time_ms: frame.timings.total().as_secs_f64() * 1e3,
        };
        (rgba, report)
    };
    codec::encode_png(&args.out, &rgba, w, h)?;
    Ok(report)
}

fn channels(v: [f64; 3]) -> String {
    format!("l {:+.5}  alpha {:+.5}  beta {:+.5}", v[0], v[1], v[2])
}

/// `mrdome color-transfer`.
///
/// # Errors
/// As [`transfer`], or when stdout cannot be written.
pub fn run(args: &ColorTransferArgs) -> anyhow::Result<()> {
    let report = transfer(args)?;
    let text = if args.json {
        serde_json::to_string_pretty(&report)? + "\n"
    } else {
        let mut text = format!(
            "{}: {}x{} on {} ({}), {:.2} ms\n",
            args.out.display(),
            report.width,
            report.height,
            report.device,
            report.path,
            report.time_ms
        );
        for (name, s) in [("video", &report.video), ("render", &report.render)] {
            text.push_str(&format!(
                "{name:<7} {:>8} samples  mean {}\n{:<24}  var  {}\n",
                s.count,
                channels(s.mean),
                "",
                channels(s.variance)
            ));
        }
        match &report.target {
            Some(t) => text.push_str(&format!(
                "target                    mean {}\n{:<24}  var  {}\n",
                channels(t.mean),
                "",
                channels(t.variance)
            )),
            None => text.push_str("no transfer: an image had no samples\n"),
        }
        text
    };
    std::io::stdout()
        .write_all(text.as_bytes())
        .context("writing the report")?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(dir: &Path, reference: bool) -> ColorTransferArgs {
        ColorTransferArgs {
            video: Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../../shared/data/greenscreen/greenscreen.jpg"),
            render: dir.join("render.png"),
            out: dir.join(if reference { "ref.png" } else { "gpu.png" }),
            variance_blend: 0.4,
            mean_blend: 1.0,
            stride: 1,
            reverse: false,
            reference,
            json: true,
        }
    }

    #[test]
    fn gpu_and_reference_paths_agree_on_a_photograph() {
        mrdome_render::skip_without_gpu!();
        let dir = std::env::temp_dir().join(format!("mrdome-color-tool-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        // The keyed person from the shared data as the render, alpha = where it is not black.
        let person =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/greenscreen/person.jpg");
        let (rgba, w, h) = codec::load_image_rgba(&person).expect("photo");
        let render: Vec<u8> = rgba
            .chunks_exact(4)
            .flat_map(|px| {
                let covered = px[..3].iter().any(|c| *c > 12);
                [px[0], px[1], px[2], if covered { 255 } else { 0 }]
            })
            .collect();
        codec::encode_png(&dir.join("render.png"), &render, w, h).expect("render png");

        let gpu = transfer(&args(&dir, false)).expect("GPU path");
        let reference = transfer(&args(&dir, true)).expect("reference path");
        assert_eq!((gpu.path, reference.path), ("gpu", "reference"));
        assert_eq!(gpu.video.count, u64::from(w * h));
        assert_eq!(gpu.render.count, reference.render.count);
        assert!(mrdome_model::color_transfer::relative_error(&gpu.video, &reference.video) <= 1e-4);
        let (g, r) = (
            gpu.target.expect("target"),
            reference.target.expect("target"),
        );
        for c in 0..3 {
            assert!((g.mean[c] - r.mean[c]).abs() <= 1e-5, "{g:?} {r:?}");
        }
        let (a, _, _) = codec::load_image_rgba(&dir.join("gpu.png")).expect("gpu png");
        let (b, _, _) = codec::load_image_rgba(&dir.join("ref.png")).expect("ref png");
        assert!(a.iter().zip(&b).all(|(x, y)| x.abs_diff(*y) <= 1));
        let json = serde_json::to_value(&gpu).expect("json");
        for field in ["video", "render", "target", "time_ms", "settings"] {
            assert!(json.get(field).is_some(), "{field} in {json}");
        }
        std::fs::remove_dir_all(&dir).expect("clean up");
    }

    #[test]
    fn bad_knobs_and_mismatched_sizes_are_clear_errors() {
        let dir = std::env::temp_dir().join(format!("mrdome-color-args-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let mut bad = args(&dir, true);
        bad.variance_blend = 1.5;
        let err = transfer(&bad).expect_err("k out of range").to_string();
        assert!(
            err.contains("variance_blend") && err.contains("--variance-blend"),
            "{err}"
        );
        bad.variance_blend = 0.4;
        bad.stride = 0;
        assert!(
            transfer(&bad)
                .expect_err("stride 0")
                .to_string()
                .contains("stride")
        );
        let small = [0u8, 0, 0, 255].repeat(4);
        codec::encode_png(&dir.join("render.png"), &small, 2, 2).expect("png");
        let err = transfer(&args(&dir, true)).expect_err("sizes differ");
        assert!(err.to_string().contains("2x2"), "{err}");
        std::fs::remove_dir_all(&dir).expect("clean up");
    }
}
