//! `mrdome bench color`: what the colour transfer costs per frame and how far it is from the
//! f64 reference, at 640x480 and 1280x720 and statistics strides 1, 2, 4, 8 and 16 (or the
//! sizes and strides asked for).
//!
//! Each size renders the default scene (the bunny, from the scene's viewpoint) over a
//! camera-like frame (gradients, stripes, noise) through the server's own per-frame path,
//! `Renderer::render_frame`: mesh pass, statistics, composite, readback. Frames alternate
//! between transfer on and off on the same targets; the transfer's cost is the difference of
//! the medians (statistics, reduction, and the extra work in the composite); where the adapter
//! has timestamps, the statistics pass is also timed alone on the GPU, in a third frame per
//! round on targets of its own, so that the frames the cost is taken from are untimed, as
//! served frames are. The error is
//! measured against the f64 reference at stride 1 on the same render (read back from the GPU),
//! the exact answer: PSNR and largest 8-bit difference of the composite, and the relative
//! error of the statistics.
//!
//! The reference region's cost is measured beside it in the same run (`--region-scene`, the
//! default scene with its table phantom): keyed frames of the table from the scene's viewpoint
//! (`KeyedRoom`), through the key, with the transfer off, with every real pixel as the
//! reference (the statistics without phantoms) and with the phantoms' region, alternating on
//! the same targets.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use mrdome_protocol::ColorTransferSettings;
use serde::Serialize;

use crate::plot::{Panel, Point, Series};
use mrdome_model::color_transfer::synthetic::synthetic_video;
use mrdome_model::color_transfer::{
    ChannelStats, Composited, Frame, RegionInputs, composite, relative_error,
};
use mrdome_model::scene::Scene;
use mrdome_render::{Gpu, Renderer, TransferRequest};

const SIZES: [(u32, u32); 2] = [(640, 480), (1280, 720)];
const STRIDES: [u32; 5] = [1, 2, 4, 8, 16];
const MAX_STRIDE: i64 = mrdome_protocol::MAX_STATS_STRIDE as i64;
const WARM_UP_FRAMES: usize = 5;

#[derive(Debug, clap::Args)]
pub struct ColorBenchArgs {
    /// Timed frames per size and stride, each with the transfer on and off.
    #[arg(long, default_value_t = 60)]
    pub frames: usize,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Also draw the speed-against-error curves into this PNG.
    #[arg(long, value_name = "FILE.png")]
    pub plot: Option<PathBuf>,
    /// Scene to render.
    #[arg(long, value_name = "FILE", default_value = "scenes/demo-dome.json")]
    pub scene: PathBuf,
    /// Measure only this frame size, WIDTHxHEIGHT (repeatable; default 640x480 and 1280x720).
    #[arg(long = "size", value_name = "WxH", value_parser = mrdome_model::scene::parse_frame_size)]
    pub sizes: Vec<(u32, u32)>,
    /// Scene with phantoms for the reference region's cost.
    #[arg(long, value_name = "FILE", default_value = "scenes/bunny-table.json")]
    pub region_scene: PathBuf,
    /// Measure only this statistics stride (repeatable; default 1, 2, 4, 8 and 16).
    #[arg(long = "stride", value_name = "S",
        value_parser = clap::value_parser!(u32).range(1..=MAX_STRIDE))]
    pub strides: Vec<u32>,
}

impl ColorBenchArgs {
    fn sizes(&self) -> Vec<(u32, u32)> {
        chosen(&self.sizes, &SIZES)
    }

    fn strides(&self) -> Vec<u32> {
        chosen(&self.strides, &STRIDES)
    }
}

/// What was asked for, each once and in order (`defaults` when nothing was).
fn chosen<T: Ord + Copy>(asked: &[T], defaults: &[T]) -> Vec<T> {
    let mut chosen = if asked.is_empty() { defaults } else { asked }.to_vec();
    chosen.sort_unstable();
    chosen.dedup();
    chosen
}

/// One size and stride.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ColorBenchRow {
    pub width: u32,
    pub height: u32,
    pub stride: u32,
    /// Median frame time with the transfer (upload, GPU work, readback), ms.
    pub frame_ms: f64,
    /// Median frame time of the same composite without it, ms.
    pub baseline_ms: f64,
    /// `frame_ms - baseline_ms`: statistics plus the extra composite work.
    pub transfer_ms: f64,
    /// Median GPU time of the statistics pass alone (both stages), from timestamps; `None`
    /// where the adapter has none.
    pub statistics_gpu_ms: Option<f64>,
    /// PSNR of the composite against the f64 reference at stride 1 (`None`: identical).
    pub psnr_db: Option<f64>,
    pub max_diff: u8,
    /// Largest relative error of any mean or variance of the video's statistics, and of the
    /// render's, against the f64 statistics at stride 1 (`color_transfer::relative_error`).
    pub video_stats_error: f64,
    pub render_stats_error: f64,
    pub video_samples: u64,
    pub render_samples: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ColorBenchReport {
    pub adapter: String,
    pub frames: usize,
    pub scene: String,
    /// Per size: the fraction of the frame the render covers (coverage >= 0.5), and the f64
    /// reference's time per frame in ms (for scale).
    pub sizes: Vec<SizeInfo>,
    pub rows: Vec<ColorBenchRow>,
    pub region_scene: String,
    pub region_rows: Vec<RegionRow>,
}

/// The reference region's cost at one size and stride, on keyed frames of a real table.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RegionRow {
    pub width: u32,
    pub height: u32,
    pub stride: u32,
    /// Median frame time with the transfer off, ms.
    pub off_ms: f64,
    /// With every real pixel as the reference: the statistics without phantoms, ms.
    pub room_ms: f64,
    /// With the phantoms' real pixels as the reference, ms.
    pub surfaces_ms: f64,
    /// `surfaces_ms - room_ms`: what looking for the phantoms adds.
    pub region_ms: f64,
    /// With the phantoms' region and each object matched on its own, ms.
    pub per_object_ms: f64,
    /// The reference the phantoms' frames used, and its pixels.
    pub kind: String,
    pub pixels: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SizeInfo {
    pub width: u32,
    pub height: u32,
    pub covered_fraction: f64,
    pub reference_ms: f64,
}

/// The median of `values` (`None` when empty).
fn median(values: &mut [f64]) -> Option<f64> {
    values.sort_unstable_by(f64::total_cmp);
    values.get(values.len() / 2).copied()
}

fn median_ms(samples: &[Duration]) -> f64 {
    let mut ms: Vec<f64> = samples.iter().map(|d| d.as_secs_f64() * 1e3).collect();
    median(&mut ms).unwrap_or(0.0)
}

/// PSNR (RGB) and largest difference of two RGBA8 frames.
pub(crate) fn image_error(a: &[u8], b: &[u8]) -> (Option<f64>, u8) {
    let (mut sum, mut n, mut max) = (0f64, 0usize, 0u8);
    for (p, q) in a.chunks_exact(4).zip(b.chunks_exact(4)) {
        for c in 0..3 {
            let d = p[c].abs_diff(q[c]);
            max = max.max(d);
            sum += f64::from(d).powi(2);
            n += 1;
        }
    }
    let mse = sum / n.max(1) as f64;
    (
        (mse > 0.0).then(|| 10.0 * (255.0f64.powi(2) / mse).log10()),
        max,
    )
}

/// Runs every size and stride.
///
/// # Errors
/// No GPU, or a frame that fails to composite.
pub fn measure(args: &ColorBenchArgs) -> anyhow::Result<ColorBenchReport> {
    let frames = args.frames.max(1);
    let gpu = Gpu::new_headless()?;
    let scene = Scene::load(&args.scene)?;
    let mut renderer = Renderer::new(&gpu, &scene)?;
    let mut rows = Vec::new();
    let mut sizes = Vec::new();
    for (w, h) in args.sizes() {
        let video = synthetic_video(w, h, 11);
        let pose = scene.default_pose(w, h);
        let mut targets = renderer.targets(w, h)?;
        // The statistics pass is timed on targets of its own, so that the frames the
        // transfer's cost is taken from are untimed, as served frames are.
        let mut timed = renderer.targets(w, h)?;
        let has_timestamps = renderer.time_statistics(&mut timed);
        let (mut out, mut plain) = (Vec::new(), Vec::new());
        renderer.render_frame(
            &mut targets,
            Some(&video),
            &pose,
            None,
            &TransferRequest::OFF,
            &mut out,
        )?;
        let wide: Vec<[f64; 4]> = renderer
            .read_render(&targets)?
            .iter()
            .map(|px| px.map(f64::from))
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
        let exact: Composited = composite(&frame, &ColorTransferSettings::default(), None);
        sizes.push(SizeInfo {
            width: w,
            height: h,
            covered_fraction: exact.render.count as f64 / (f64::from(w) * f64::from(h)),
            reference_ms: started.elapsed().as_secs_f64() * 1e3,
        });
        for stride in args.strides() {
            let settings = ColorTransferSettings {
                stride,
                ..Default::default()
            };
            let on = TransferRequest::from_settings(&settings);
            let (mut with, mut without, mut gpu_ms) = (Vec::new(), Vec::new(), Vec::new());
            let mut report = None;
            for i in 0..WARM_UP_FRAMES + frames {
                let r = renderer
                    .render_frame(&mut targets, Some(&video), &pose, None, &on, &mut out)
                    .context("frame with colour transfer")?;
                report = r.transfer;
                let off = renderer
                    .render_frame(
                        &mut targets,
                        Some(&video),
                        &pose,
                        None,
                        &TransferRequest::OFF,
                        &mut plain,
                    )
                    .context("frame without colour transfer")?;
                if has_timestamps {
                    let t = renderer
                        .render_frame(&mut timed, Some(&video), &pose, None, &on, &mut plain)
                        .context("frame with the statistics timed")?;
                    if i >= WARM_UP_FRAMES {
                        gpu_ms.extend(t.transfer.and_then(|t| t.statistics_gpu_ms));
                    }
                }
                if i >= WARM_UP_FRAMES {
                    with.push(r.timings.total());
                    without.push(off.timings.total());
                }
            }
            let stats = report.context("the bunny is not in view: no statistics ran")?;
            let (psnr_db, max_diff) = image_error(&out, &exact.rgba);
            let err = |g: &ChannelStats, r: &ChannelStats| relative_error(g, r);
            let (frame_ms, baseline_ms) = (median_ms(&with), median_ms(&without));
            rows.push(ColorBenchRow {
                width: w,
                height: h,
                stride,
                frame_ms,
                baseline_ms,
                transfer_ms: frame_ms - baseline_ms,
                statistics_gpu_ms: median(&mut gpu_ms),
                psnr_db,
                max_diff,
                video_stats_error: err(&stats.video, &exact.video),
                render_stats_error: err(&stats.render, &exact.render),
                video_samples: stats.video.count,
                render_samples: stats.render.count,
            });
            eprint!("\rbench color: {w}x{h} stride {stride}   ");
        }
    }
    let region_scene = Scene::load(&args.region_scene)?;
    let region_rows = measure_region(&gpu, &region_scene, args, frames)?;
    eprintln!();
    Ok(ColorBenchReport {
        adapter: gpu.adapter_info().name.clone(),
        frames,
        scene: scene.name.clone(),
        sizes,
        rows,
        region_scene: region_scene.name.clone(),
        region_rows,
    })
}

/// The reference region's rows: keyed frames of the table, transfer off, every real pixel,
/// and the phantoms' region, alternating.
fn measure_region(
    gpu: &Gpu,
    scene: &Scene,
    args: &ColorBenchArgs,
    frames: usize,
) -> anyhow::Result<Vec<RegionRow>> {
    use mrdome_model::chroma_key::{KeyParams, Keyer};
    use mrdome_model::color_transfer::synthetic::KeyedRoom;
    use mrdome_protocol::{KeyColor, ReferenceRegion, ReferenceSettings};

    anyhow::ensure!(
        !scene.phantoms.is_empty(),
        "{}: the region scene needs phantoms",
        args.region_scene.display()
    );
    let mut renderer = Renderer::new(gpu, scene)?;
    let mut rows = Vec::new();
    for (w, h) in args.sizes() {
        let room = KeyedRoom::table_scene(w, h);
        let (camera, _) = room.frame([0.9, 0.85, 0.8], None, 7);
        let camera: Vec<u8> = camera
            .chunks_exact(4)
            .flat_map(|p| [p[0], p[1], p[2], 255])
            .collect();
        let keyer = Keyer::new(KeyColor(room.key), KeyParams::default())?;
        let pose = scene.default_pose(w, h);
        let mut targets = renderer.targets(w, h)?;
        let mut out = Vec::new();
        for stride in args.strides() {
            let request = |region, per_object| {
                TransferRequest::from_settings(&ColorTransferSettings {
                    stride,
                    reference: ReferenceSettings {
                        region,
                        ..scene.color_transfer.reference
                    },
                    per_object,
                    ..Default::default()
                })
            };
            let variants = [
                TransferRequest::OFF,
                request(ReferenceRegion::Room, false),
                request(ReferenceRegion::Auto, false),
                request(ReferenceRegion::Auto, true),
            ];
            let mut times: [Vec<Duration>; 4] = Default::default();
            let mut used = None;
            for i in 0..WARM_UP_FRAMES + frames {
                for (v, request) in variants.iter().enumerate() {
                    let r = renderer
                        .render_frame(
                            &mut targets,
                            Some(&camera),
                            &pose,
                            Some(&keyer),
                            request,
                            &mut out,
                        )
                        .context("keyed frame of the table")?;
                    if v == 2 {
                        used = r.transfer.and_then(|t| t.reference_used(stride));
                    }
                    if i >= WARM_UP_FRAMES {
                        times[v].push(r.timings.total());
                    }
                }
            }
            let used = used.context("the table's bunny is not in view: no statistics ran")?;
            let [off_ms, room_ms, surfaces_ms, per_object_ms] = times.map(|t| median_ms(&t));
            rows.push(RegionRow {
                width: w,
                height: h,
                stride,
                off_ms,
                room_ms,
                surfaces_ms,
                region_ms: surfaces_ms - room_ms,
                per_object_ms,
                kind: format!("{:?}", used.kind).to_lowercase(),
                pixels: used.pixels,
            });
            eprint!("\rbench color: reference region {w}x{h} stride {stride}   ");
        }
    }
    Ok(rows)
}

impl ColorBenchReport {
    /// The report as an aligned text table.
    pub fn table(&self) -> String {
        let mut text = format!(
            "mrdome bench color: scene {:?}, {} frames per row, transfer on and off alternating\nadapter: {}\n\n{:<10} {:>6} {:>9} {:>11} {:>11} {:>8} {:>9} {:>8} {:>10} {:>10}\n",
            self.scene,
            self.frames,
            self.adapter,
            "size",
            "stride",
            "frame ms",
            "baseline ms",
            "transfer ms",
            "stats ms",
            "PSNR dB",
            "max diff",
            "video err",
            "render err"
        );
        for r in &self.rows {
            let psnr = r.psnr_db.map_or("inf".to_owned(), |p| format!("{p:.1}"));
            let gpu = r
                .statistics_gpu_ms
                .map_or("-".to_owned(), |ms| format!("{ms:.3}"));
            text.push_str(&format!(
                "{:<10} {:>6} {:>9.3} {:>11.3} {:>11.3} {:>8} {:>9} {:>8} {:>10.2e} {:>10.2e}\n",
                format!("{}x{}", r.width, r.height),
                r.stride,
                r.frame_ms,
                r.baseline_ms,
                r.transfer_ms,
                gpu,
                psnr,
                r.max_diff,
                r.video_stats_error,
                r.render_stats_error
            ));
        }
        for s in &self.sizes {
            text.push_str(&format!(
                "\n{}x{}: render covers {:.1} % of the frame; f64 reference {:.1} ms per frame",
                s.width,
                s.height,
                100.0 * s.covered_fraction,
                s.reference_ms
            ));
        }
        text.push_str(&format!(
            "\n\nreference region: scene {:?}, keyed frames of its table, alternating\n{:<10} {:>6} {:>8} {:>12} {:>12} {:>10} {:>14} {:>9} {:>9}\n",
            self.region_scene,
            "size",
            "stride",
            "off ms",
            "all real ms",
            "phantoms ms",
            "region ms",
            "per object ms",
            "reference",
            "pixels"
        ));
        for r in &self.region_rows {
            text.push_str(&format!(
                "{:<10} {:>6} {:>8.3} {:>12.3} {:>12.3} {:>10.3} {:>14.3} {:>9} {:>9}\n",
                format!("{}x{}", r.width, r.height),
                r.stride,
                r.off_ms,
                r.room_ms,
                r.surfaces_ms,
                r.region_ms,
                r.per_object_ms,
                r.kind,
                r.pixels
            ));
        }
        text
    }

    /// Time against error, one curve per frame size (and image): statistics error and PSNR.
    pub fn panels(&self) -> Vec<Panel> {
        let curve =
            |name: String, color, w: u32, h: u32, y: &dyn Fn(&ColorBenchRow) -> f64| Series {
                name,
                color,
                points: self
                    .rows
                    .iter()
                    .filter(|r| (r.width, r.height) == (w, h))
                    .map(|r| Point {
                        x: r.transfer_ms,
                        y: y(r),
                        label: format!("S{}", r.stride),
                    })
                    .collect(),
            };
        let colors = [
            ([200, 40, 40], [240, 150, 60]),
            ([30, 90, 200], [60, 170, 170]),
        ];
        let mut stats = Vec::new();
        let mut psnr = Vec::new();
        for (size, (dark, light)) in self.sizes.iter().zip(colors.into_iter().cycle()) {
            let (w, h) = (size.width, size.height);
            stats.push(curve(format!("{w}x{h} video"), dark, w, h, &|r| {
                r.video_stats_error.max(1e-9)
            }));
            stats.push(curve(format!("{w}x{h} render"), light, w, h, &|r| {
                r.render_stats_error.max(1e-9)
            }));
            psnr.push(curve(format!("{w}x{h}"), dark, w, h, &|r| {
                r.psnr_db.unwrap_or(99.0)
            }));
        }
        vec![
            Panel {
                title: "Statistics error".into(),
                x_label: "transfer cost per frame, ms".into(),
                y_label: "relative error".into(),
                log_x: false,
                log_y: true,
                series: stats,
            },
            Panel {
                title: "Composite PSNR".into(),
                x_label: "transfer cost per frame, ms".into(),
                y_label: "PSNR, dB (99: exact)".into(),
                log_x: false,
                log_y: false,
                series: psnr,
            },
        ]
    }
}

/// `mrdome bench color`: runs [`measure`], prints the report and draws the plot.
///
/// # Errors
/// As [`measure`], or when the output cannot be written.
pub fn run(args: &ColorBenchArgs) -> anyhow::Result<()> {
    let report = measure(args)?;
    crate::bench::plot_and_print(
        &report,
        args.plot.as_deref(),
        || report.panels(),
        args.json,
        || report.table(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn image_error_is_psnr_over_rgb_and_the_largest_difference() {
        let a = [10u8, 20, 30, 255].repeat(4);
        assert_eq!(image_error(&a, &a), (None, 0));
        let mut b = a.clone();
        b[0] = 13;
        b[3] = 0;
        let (psnr, max) = image_error(&a, &b);
        // One channel of twelve off by 3 (alpha is not counted): MSE 9 / 12.
        let expected = 10.0 * (255.0f64.powi(2) / 0.75).log10();
        assert!((psnr.expect("finite") - expected).abs() < 1e-9);
        assert_eq!(max, 3);
    }

    #[test]
    fn the_report_prints_every_row_and_draws_two_panels() {
        let row = |stride, psnr_db| ColorBenchRow {
            width: 640,
            height: 480,
            stride,
            frame_ms: 4.0,
            baseline_ms: 3.0,
            transfer_ms: 1.0 / f64::from(stride),
            statistics_gpu_ms: (stride > 1).then_some(0.5),
            psnr_db,
            max_diff: 1,
            video_stats_error: 1e-6 * f64::from(stride),
            render_stats_error: 1e-5 * f64::from(stride),
            video_samples: 307_200 / u64::from(stride * stride),
            render_samples: 9_000,
        };
        let report = ColorBenchReport {
            adapter: "test".into(),
            frames: 3,
            scene: "t".into(),
            sizes: vec![SizeInfo {
                width: 640,
                height: 480,
                covered_fraction: 0.02,
                reference_ms: 40.0,
            }],
            rows: vec![row(1, None), row(4, Some(61.5))],
            region_scene: "table".into(),
            region_rows: vec![RegionRow {
                width: 640,
                height: 480,
                stride: 1,
                off_ms: 3.0,
                room_ms: 4.0,
                surfaces_ms: 4.5,
                region_ms: 0.5,
                per_object_ms: 5.0,
                kind: "surfaces".into(),
                pixels: 40_000,
            }],
        };
        let table = report.table();
        assert!(table.contains("inf") && table.contains("61.5"), "{table}");
        assert_eq!(table.matches("640x480").count(), 4, "{table}");
        assert!(
            table.contains("surfaces") && table.contains("40000"),
            "{table}"
        );
        // The statistics pass's GPU time where there is one, a dash where not.
        assert!(
            table.contains(" 0.500 ") && table.contains(" - "),
            "{table}"
        );
        // One curve per image and size measured (only 640x480 here).
        let panels = report.panels();
        assert_eq!(panels.len(), 2);
        assert_eq!(panels[0].series.len(), 2);
        assert_eq!(panels[0].series[0].points.len(), 2);
        assert_eq!(panels[1].series.len(), 1);
    }
}
