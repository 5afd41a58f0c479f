//! `mrdome bench pipeline`: where a frame's time goes, stage by stage, on this machine's GPU.
//!
//! One procedural camera frame (smooth gradients, edges and sensor-like noise, so it
//! compresses like video) is JPEG-encoded once; then every frame is decoded, uploaded,
//! rendered from a pose orbiting the scene, read back and encoded, exactly as the render thread
//! does, timing each stage. The *codec floor* is decode + encode of the same frame alone,
//! measured the same way: the cost no renderer can avoid, so `total / codec floor` says how
//! much the GPU path adds. Medians and 99th percentiles in milliseconds; a table, or JSON.
//! Beside them, how many of the machine's cores the process kept busy over the timed frames
//! (its CPU time over their wall time, every thread of it, the GPU driver's included), and so
//! how much of the frame time the cores spent idle: what overlapping the stages could use.

use std::io::Write;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use mrdome_protocol::{Intrinsics, KeyColor, Pose, SyntheticCamera};
use serde::Serialize;

use mrdome_model::chroma_key::Keyer;
use mrdome_model::codec::JpegCodec;
use mrdome_model::imposter::Card;
use mrdome_model::scene::{Scene, parse_frame_size};
use mrdome_render::imposter_pass::BODY_LAYER;
use mrdome_render::{Frame, Gpu, Renderer, TransferRequest};
use mrdome_render::{Imposter, People};

/// Frames rendered before timing starts: pipeline caches, first mappings, allocator growth.
const WARM_UP_FRAMES: usize = 10;

#[derive(Debug, clap::Args)]
pub struct PipelineBenchArgs {
    /// Frame size, WIDTHxHEIGHT.
    #[arg(long, default_value = "1280x720", value_parser = parse_frame_size)]
    pub size: (u32, u32),
    /// Timed frames (after 10 warm-up frames).
    #[arg(long, default_value_t = 200)]
    pub frames: usize,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Scene to render.
    #[arg(long, value_name = "FILE", default_value = "scenes/demo-dome.json")]
    pub scene: PathBuf,
    /// JPEG quality of the camera frame and of the encoded output.
    #[arg(long, default_value_t = 85)]
    pub quality: u8,
    /// Key colour the frames are keyed with, as the server keys a user's frames ("none": the
    /// frames are not keyed, the render is drawn over the video).
    #[arg(long, value_name = "#RRGGBB|none", default_value = "#00c83c")]
    pub key_color: String,
    /// Other people standing in the dome, drawn as imposters in every frame.
    #[arg(long, default_value_t = 0)]
    pub people: usize,
    /// Also time the colour-statistics pass on the GPU, with two timestamps a frame (where the
    /// device has them; served frames write none, so the other stages are then not quite a
    /// served frame's).
    #[arg(long)]
    pub time_statistics: bool,
}

/// Median and 99th percentile of one stage.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StageStats {
    pub stage: &'static str,
    pub median_ms: f64,
    pub p99_ms: f64,
}

impl StageStats {
    fn of(stage: &'static str, samples: &mut [Duration]) -> Self {
        samples.sort_unstable();
        Self {
            stage,
            median_ms: ms(percentile(samples, 0.5)),
            p99_ms: ms(percentile(samples, 0.99)),
        }
    }
}

/// The median of `values`: the middle one, or the mean of the middle two (`None` for none).
pub fn median(mut values: Vec<f64>) -> Option<f64> {
    values.sort_by(f64::total_cmp);
    let n = values.len();
    match n {
        0 => None,
        _ if n % 2 == 1 => Some(values[n / 2]),
        _ => Some((values[n / 2 - 1] + values[n / 2]) / 2.0),
    }
}

/// Nearest-rank percentile of sorted samples (zero for none).
pub fn percentile(sorted: &[Duration], p: f64) -> Duration {
    if sorted.is_empty() {
        return Duration::ZERO;
    }
    let rank = (p * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

/// A duration in milliseconds.
pub fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PipelineReport {
    pub adapter: String,
    pub backend: String,
    pub device_type: String,
    pub width: u32,
    pub height: u32,
    pub frames: usize,
    pub warm_up_frames: usize,
    pub jpeg_quality: u8,
    pub camera_jpeg_bytes: usize,
    /// decode, upload, render, readback, encode.
    pub stages: Vec<StageStats>,
    pub total: StageStats,
    pub codec_floor: StageStats,
    /// Median total over median codec floor.
    pub total_over_codec_floor: f64,
    /// The machine's cores (as the process may use them).
    pub cores: usize,
    /// The cores the process kept busy on average over the timed frames: its CPU time over
    /// their wall time.
    pub busy_cores: f64,
    /// The share of the cores' time over the timed frames the process left idle.
    pub idle_fraction: f64,
    /// With `--time-statistics`, the colour-statistics pass's GPU time over the timed frames
    /// that ran it (absent where the device has no timestamps or no frame ran it).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub statistics_gpu: Option<StageStats>,
}

impl PipelineReport {
    /// The report as an aligned text table.
    pub fn table(&self) -> String {
        let mut text = format!(
            "mrdome bench pipeline: {}x{}, {} frames after {} warm-up, JPEG q{} ({} byte camera frame)\nadapter: {} ({}, {})\n\n{:<12} {:>10} {:>10}\n",
            self.width,
            self.height,
            self.frames,
            self.warm_up_frames,
            self.jpeg_quality,
            self.camera_jpeg_bytes,
            self.adapter,
            self.backend,
            self.device_type,
            "stage",
            "median ms",
            "p99 ms"
        );
        let statistics = self.statistics_gpu.iter();
        for s in self
            .stages
            .iter()
            .chain([&self.total, &self.codec_floor])
            .chain(statistics)
        {
            text.push_str(&format!(
                "{:<12} {:>10.3} {:>10.3}\n",
                s.stage, s.median_ms, s.p99_ms
            ));
        }
        text.push_str(&format!(
            "\ntotal / codec floor: {:.2}x\ncores busy over the frames: {:.2} of {} ({:.0} % of their time idle)\n",
            self.total_over_codec_floor,
            self.busy_cores,
            self.cores,
            100.0 * self.idle_fraction
        ));
        text
    }
}

/// A camera-like frame: lit gradients, a few hard edges and per-pixel noise.
fn camera_frame(width: u32, height: u32) -> Vec<u8> {
    let mut noise = 0x2545_f491_4f6c_dd1d_u64;
    let mut rgba = Vec::with_capacity(width as usize * height as usize * 4);
    for y in 0..height {
        for x in 0..width {
            let (u, v) = (
                f64::from(x) / f64::from(width),
                f64::from(y) / f64::from(height),
            );
            noise ^= noise << 13;
            noise ^= noise >> 7;
            noise ^= noise << 17;
            let grain = (noise % 13) as f64 - 6.0;
            let stripes = if ((u * 12.0).floor() as i64 + (v * 7.0).floor() as i64) % 5 == 0 {
                35.0
            } else {
                0.0
            };
            let detail = 18.0 * (u * 90.0).sin() * (v * 60.0).cos();
            let base = [60.0 + 140.0 * u, 150.0 - 70.0 * v, 90.0 + 60.0 * u * v];
            let px = base.map(|b| (b + stripes + detail + grain).clamp(0.0, 255.0) as u8);
            rgba.extend_from_slice(&[px[0], px[1], px[2], 255]);
        }
    }
    rgba
}

/// The pose of frame `i` of `n`: one orbit around the dome's centre, as synthetic clients fly.
fn orbit_pose(i: usize, n: usize, width: u32, height: u32) -> anyhow::Result<Pose> {
    let angle = std::f32::consts::TAU * i as f32 / n.max(1) as f32;
    let position = [2.6 * angle.sin(), 1.45, 2.6 * angle.cos()];
    Pose::look_at(
        position,
        [0.0, 0.35, 0.0],
        Intrinsics::from_vertical_fov(width, height, 60.0),
    )
    .context("orbit pose")
}

fn progress(done: usize, total: usize, what: &str) {
    if total >= 20 && (done.is_multiple_of(total / 10) || done == total) {
        // stderr is unbuffered: the line shows at once, and stdout stays clean for --json.
        eprint!("\rbench pipeline: {what} {done}/{total}");
        if done == total {
            eprintln!();
        }
    }
}

/// Runs the benchmark and returns its report.
///
/// # Errors
/// No GPU, an invalid scene, or a frame that fails to decode, render or encode.
pub fn measure(args: &PipelineBenchArgs) -> anyhow::Result<PipelineReport> {
    if args.frames == 0 {
        bail!("--frames must be at least 1");
    }
    let (width, height) = args.size;
    let scene = Scene::load(&args.scene)?;
    let gpu = Gpu::new_headless()?;
    let mut renderer = Renderer::new(&gpu, &scene)?;
    let mut targets = renderer.targets(width, height)?;
    let timed = args.time_statistics && renderer.time_statistics(&mut targets);
    if args.time_statistics && !timed {
        eprintln!("bench pipeline: this device has no timestamps; the statistics are not timed");
    }
    let keyer = match args.key_color.as_str() {
        "none" => None,
        text => {
            let color: KeyColor = text
                .parse()
                .map_err(|e| anyhow::anyhow!("--key-color: {e}"))?;
            Some(Keyer::new(color, scene.keying.params)?)
        }
    };
    // People on a circle around the scene's centre, facing it; the bench's camera orbits
    // outside them.
    let people: Vec<Pose> = (0..args.people)
        .map(|k| {
            let angle = std::f32::consts::TAU * k as f32 / args.people.max(1) as f32;
            let eyes = [1.4 * angle.cos(), 1.65, 1.4 * angle.sin()];
            Pose::look_at(
                eyes,
                [0.0, 1.0, 0.0],
                Intrinsics::from_vertical_fov(640, 480, 60.0),
            )
            .context("person pose")
        })
        .collect::<anyhow::Result<_>>()?;
    let mut codec = JpegCodec::new()?;
    let mut camera_jpeg = Vec::new();
    // A keyed bench films a person in front of cloth of its key colour, as a load client
    // does; an unkeyed one a textured room.
    let video = match &keyer {
        Some(k) => {
            let mut rgba = Vec::new();
            SyntheticCamera::new(7, width, height, k.color()).render_into(0.0, &mut rgba);
            rgba
        }
        None => camera_frame(width, height),
    };
    codec.encode_rgba(&video, width, height, args.quality, &mut camera_jpeg)?;

    let (mut decoded, mut rendered, mut encoded) = (Vec::new(), Vec::new(), Vec::new());
    let n = args.frames;
    let mut samples: [Vec<Duration>; 6] = std::array::from_fn(|_| Vec::with_capacity(n));
    let mut statistics = Vec::new();
    let mut timed_from = None;
    for i in 0..WARM_UP_FRAMES + n {
        if i == WARM_UP_FRAMES {
            timed_from = Some((Instant::now(), process_cpu()?));
        }
        let pose = orbit_pose(i, n, width, height)?;
        let started = Instant::now();
        codec.decode_rgba(&camera_jpeg, width, height, &mut decoded)?;
        let decode = started.elapsed();
        let cards: Vec<Imposter> = people
            .iter()
            .map(|p| Imposter {
                card: Card::facing(
                    p.position.map(f64::from),
                    f64::from(scene.floor_y),
                    pose.position.map(f64::from),
                ),
                layer: BODY_LAYER,
            })
            .collect();
        let frame = Frame {
            camera_rgba: Some(&decoded),
            pose: &pose,
            keyer: keyer.as_ref(),
            people: People {
                imposters: &cards,
                captures: &[],
                // As served: everyone in the dome casts shadows in virtual light.
                casters: &cards,
                seen_at: None,
            },
            transfer: &TransferRequest::from_settings(&scene.color_transfer),
        };
        let report = renderer.render_user_frame(&mut targets, &frame, &mut rendered)?;
        let t = report.timings;
        let started = Instant::now();
        codec.encode_rgba(&rendered, width, height, args.quality, &mut encoded)?;
        let encode = started.elapsed();
        if i >= WARM_UP_FRAMES {
            let stages = [decode, t.upload, t.render, t.readback, encode];
            for (k, d) in stages.iter().enumerate() {
                samples[k].push(*d);
            }
            samples[5].push(stages.iter().sum());
            let gpu_ms = report.transfer.and_then(|t| t.statistics_gpu_ms);
            statistics.extend(gpu_ms.map(|ms| Duration::from_secs_f64(ms / 1e3)));
            progress(i + 1 - WARM_UP_FRAMES, n, "frame");
        }
    }

    let (started, cpu) = timed_from.context("no frame was timed")?;
    let (wall, cpu) = (started.elapsed(), process_cpu()?.saturating_sub(cpu));
    let cores = std::thread::available_parallelism().map_or(1, std::num::NonZero::get);
    let busy_cores = cpu.as_secs_f64() / wall.as_secs_f64().max(1e-9);

    let mut floor = Vec::with_capacity(n);
    for i in 0..WARM_UP_FRAMES + n {
        let started = Instant::now();
        codec.decode_rgba(&camera_jpeg, width, height, &mut decoded)?;
        codec.encode_rgba(&decoded, width, height, args.quality, &mut encoded)?;
        if i >= WARM_UP_FRAMES {
            floor.push(started.elapsed());
            progress(i + 1 - WARM_UP_FRAMES, n, "codec floor");
        }
    }

    let names = ["decode", "upload", "render", "readback", "encode"];
    let stages: Vec<StageStats> = names
        .iter()
        .zip(samples.iter_mut())
        .map(|(name, s)| StageStats::of(name, s))
        .collect();
    let total = StageStats::of("total", &mut samples[5]);
    let codec_floor = StageStats::of("codec floor", &mut floor);
    let info = gpu.adapter_info();
    Ok(PipelineReport {
        adapter: info.name.clone(),
        backend: format!("{:?}", info.backend),
        device_type: format!("{:?}", info.device_type),
        width,
        height,
        frames: n,
        warm_up_frames: WARM_UP_FRAMES,
        jpeg_quality: args.quality,
        camera_jpeg_bytes: camera_jpeg.len(),
        total_over_codec_floor: total.median_ms / codec_floor.median_ms.max(1e-9),
        cores,
        busy_cores,
        idle_fraction: (1.0 - busy_cores / cores as f64).clamp(0.0, 1.0),
        stages,
        total,
        codec_floor,
        statistics_gpu: (!statistics.is_empty())
            .then(|| StageStats::of("stats (GPU)", &mut statistics)),
    })
}

/// This process's CPU time so far, every thread of it.
pub fn process_cpu() -> anyhow::Result<Duration> {
    Ok(cpu_time::ProcessTime::try_now()
        .context("cannot read this process's CPU time")?
        .as_duration())
}

/// `mrdome bench pipeline`: runs [`measure`] and prints its report.
///
/// # Errors
/// As [`measure`], or when stdout cannot be written.
pub fn run_pipeline(args: &PipelineBenchArgs) -> anyhow::Result<()> {
    let report = measure(args)?;
    print_report(&report, args.json, || report.table())
}

/// Draws a benchmark's speed-against-error `panels` into `plot` when asked, then prints the
/// report ([`print_report`]).
///
/// # Errors
/// When the plot cannot be written, or as [`print_report`].
pub fn plot_and_print<T: serde::Serialize>(
    report: &T,
    plot: Option<&std::path::Path>,
    panels: impl FnOnce() -> Vec<crate::plot::Panel>,
    json: bool,
    table: impl FnOnce() -> String,
) -> anyhow::Result<()> {
    if let Some(path) = plot {
        crate::plot::save(&panels(), path)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    print_report(report, json, table)
}

/// Prints a benchmark's report on stdout: pretty JSON with `json`, else its `table`.
///
/// # Errors
/// When the report does not serialise or stdout cannot be written.
pub fn print_report<T: serde::Serialize>(
    report: &T,
    json: bool,
    table: impl FnOnce() -> String,
) -> anyhow::Result<()> {
    let text = if json {
        serde_json::to_string_pretty(report)? + "\n"
    } else {
        table()
    };
    std::io::stdout()
        .write_all(text.as_bytes())
        .context("writing the report")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_takes_the_middle_or_the_mean_of_the_two() {
        assert_eq!(median(vec![]), None);
        assert_eq!(median(vec![0.9]), Some(0.9));
        assert_eq!(median(vec![1.0, 0.5, 0.8]), Some(0.8));
        assert_eq!(median(vec![1.0, 0.5, 0.75, 0.25]), Some(0.625));
    }

    #[test]
    fn percentiles_use_nearest_rank() {
        let samples: Vec<Duration> = (1..=200).map(Duration::from_millis).collect();
        assert_eq!(percentile(&samples, 0.5), Duration::from_millis(100));
        assert_eq!(percentile(&samples, 0.99), Duration::from_millis(198));
        assert_eq!(percentile(&samples[..1], 0.99), Duration::from_millis(1));
        assert_eq!(percentile(&[], 0.5), Duration::ZERO);
    }

    #[test]
    fn a_short_run_times_every_stage_and_the_statistics_when_asked() {
        mrdome_render::skip_without_gpu!();
        let scene =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenes/demo-dome.json");
        let args = |time_statistics| PipelineBenchArgs {
            size: (96, 64),
            frames: 3,
            json: true,
            scene: scene.clone(),
            quality: 85,
            key_color: "#00c83c".to_owned(),
            people: 1,
            time_statistics,
        };
        let plain = measure(&args(false)).expect("bench");
        assert_eq!(plain.stages.len(), 5);
        assert!(plain.total.median_ms > 0.0 && plain.codec_floor.median_ms > 0.0);
        assert_eq!(plain.statistics_gpu, None);
        let json = serde_json::to_value(&plain).expect("json");
        assert!(
            json.get("statistics_gpu").is_none(),
            "absent, not null: {json}"
        );
        let timed = measure(&args(true)).expect("bench");
        let has_timestamps = mrdome_render::test_gpu::gpu()
            .device()
            .features()
            .contains(wgpu::Features::TIMESTAMP_QUERY);
        match &timed.statistics_gpu {
            Some(s) => {
                assert!(has_timestamps);
                assert!(s.median_ms > 0.0 && s.p99_ms >= s.median_ms, "{s:?}");
                assert!(timed.table().contains("stats (GPU)"));
            }
            None => assert!(
                !has_timestamps,
                "the device has timestamps, the report none"
            ),
        }
    }

    #[test]
    fn camera_frame_compresses_like_video() {
        let frame = camera_frame(320, 180);
        let mut codec = JpegCodec::new().expect("codec");
        let mut jpeg = Vec::new();
        codec
            .encode_rgba(&frame, 320, 180, 85, &mut jpeg)
            .expect("encode");
        // Neither a flat frame (a few hundred bytes) nor incompressible noise (~1 byte/pixel).
        let bytes_per_pixel = jpeg.len() as f64 / (320.0 * 180.0);
        assert!(
            (0.05..0.8).contains(&bytes_per_pixel),
            "{bytes_per_pixel} bytes per pixel"
        );
    }
}
