//! The dome's image without a server: `mrdome render --dome` (one domemaster PNG) and
//! `mrdome bench dome` (the cube faces, the warp and the encode timed at 1024, 2048 and 4096
//! square against face size, each measured against an f64 ray-cast domemaster).
//!
//! [`DomeRender`] draws the cube faces a dome needs in one submission (`Renderer::render_view`,
//! the renderer's views of several cameras), with no camera frame, so every pixel is the
//! virtual world or the scene's backdrop, and warps them through the server's own table
//! (`mrdome_server::dome::Warp`). [`reference()`] ray-casts the same output in f64: each pixel's
//! direction from `DomeMapping`, what it sees from `mrdome_model::raytrace::Reference`, encoded
//! to sRGB; the backdrop where it meets no mesh, the background outside the image circle.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use serde::Serialize;

use mrdome_model::codec::{self, JpegCodec};
use mrdome_model::color::encode_srgb8;
use mrdome_model::raytrace::Reference;
use mrdome_model::scene::Scene;
use mrdome_render::{Frame, FrameTargets, Gpu, People, Renderer, TransferRequest};
use mrdome_server::config::DomeConfig;
use mrdome_server::dome::{DomeMapping, FACES, Warp, face_size};

use crate::plot::{Panel, Point, Series};

/// The cube faces a dome needs, drawn and warped into its output.
#[derive(Debug)]
pub struct DomeRender {
    warp: Warp,
    /// The faces drawn (indices into [`FACES`]), and a target for each.
    order: Vec<usize>,
    targets: Vec<FrameTargets>,
    faces: [Vec<u8>; 6],
}

/// How long one dome frame took, by part.
#[derive(Debug, Clone, Copy, Default)]
pub struct DomeTimes {
    pub faces: Duration,
    pub warp: Duration,
}

impl DomeRender {
    /// The faces of `dome` at `face` pixels across their 90 degrees (drawn with their border),
    /// with targets from `renderer`.
    ///
    /// # Errors
    /// Settings out of range, a mesh file refused, or targets the GPU cannot make.
    pub fn new(renderer: &Renderer, dome: &DomeConfig, face: u32) -> anyhow::Result<Self> {
        let warp = Warp::new(dome, face).map_err(anyhow::Error::msg)?;
        let order: Vec<usize> = (0..FACES.len()).filter(|&i| warp.needed()[i]).collect();
        let side = warp.target_side();
        let targets = order
            .iter()
            .map(|_| renderer.targets(side, side))
            .collect::<Result<_, _>>()?;
        Ok(Self {
            warp,
            order,
            targets,
            faces: Default::default(),
        })
    }

    /// The warp it draws through.
    pub fn warp(&self) -> &Warp {
        &self.warp
    }

    /// Draws the faces with `renderer` in one submission and warps them into `out` (RGBA8,
    /// the warp's output size).
    ///
    /// # Errors
    /// A GPU failure.
    pub fn frame(
        &mut self,
        renderer: &mut Renderer,
        out: &mut Vec<u8>,
    ) -> anyhow::Result<DomeTimes> {
        let started = Instant::now();
        let off = TransferRequest::OFF;
        let poses = self.warp.poses();
        let frames: Vec<Frame<'_>> = self
            .order
            .iter()
            .map(|&i| Frame {
                camera_rgba: None,
                pose: &poses[i],
                keyer: None,
                people: People::default(),
                transfer: &off,
            })
            .collect();
        let mut images: Vec<Vec<u8>> = self
            .order
            .iter()
            .map(|&i| std::mem::take(&mut self.faces[i]))
            .collect();
        let rendered = renderer.render_view(&mut self.targets, &frames, &mut images);
        for (&i, image) in self.order.iter().zip(images) {
            self.faces[i] = image;
        }
        rendered.context("drawing the cube faces")?;
        let faces = started.elapsed();
        let started = Instant::now();
        self.warp.warp(&self.faces, out);
        Ok(DomeTimes {
            faces,
            warp: started.elapsed(),
        })
    }
}

/// The f64 ray-cast of `scene`'s dome output: the sRGB colour of each pixel at `pixels`
/// (`(x, y)` pixel indices), on every core; where no mesh is hit, the scene's surround along
/// the ray, or its backdrop.
///
/// # Errors
/// A scene the ray tracer does not model (environment light), or settings out of range.
pub fn reference(
    scene: &Scene,
    dome: &DomeConfig,
    pixels: &[(u32, u32)],
) -> anyhow::Result<Vec<[u8; 3]>> {
    let tracer = Reference::new(scene).map_err(|e| anyhow::anyhow!("the ray tracer: {e}"))?;
    let mapping = DomeMapping::new(dome).map_err(anyhow::Error::msg)?;
    let eye = dome.eye.map(f64::from);
    let backdrop = scene.backdrop_srgb;
    let background = dome.background.0;
    let shade = |&(x, y): &(u32, u32)| -> [u8; 3] {
        let Some((dir, gain)) = mapping.direction(f64::from(x) + 0.5, f64::from(y) + 0.5) else {
            return background;
        };
        let srgb = match (tracer.ray(eye, dir), &scene.surround) {
            (Some(sample), _) => sample.radiance.map(encode_srgb8),
            (None, Some(surround)) => surround.radiance_at(eye, dir).map(encode_srgb8),
            (None, None) => backdrop,
        };
        srgb.map(|c| (f64::from(c) * gain).round().clamp(0.0, 255.0) as u8)
    };
    let threads = std::thread::available_parallelism().map_or(1, usize::from);
    let chunk = pixels.len().div_ceil(threads).max(1);
    let mut out = vec![[0u8; 3]; pixels.len()];
    std::thread::scope(|scope| {
        for (part, into) in pixels.chunks(chunk).zip(out.chunks_mut(chunk)) {
            scope.spawn(move || {
                for (pixel, colour) in part.iter().zip(into) {
                    *colour = shade(pixel);
                }
            });
        }
    });
    Ok(out)
}

/// Every pixel of a `width` x `height` image, or an even `grid` x `grid` sample of them where
/// the image has more.
pub fn sample_pixels(width: u32, height: u32, grid: u32) -> Vec<(u32, u32)> {
    let axis = |n: u32| -> Vec<u32> {
        if n <= grid {
            (0..n).collect()
        } else {
            (0..grid)
                .map(|i| ((u64::from(i) * u64::from(n)) / u64::from(grid)) as u32)
                .collect()
        }
    };
    let (xs, ys) = (axis(width), axis(height));
    ys.iter()
        .flat_map(|&y| xs.iter().map(move |&x| (x, y)))
        .collect()
}

/// How far an image is from the reference at its sample pixels, in 8-bit sRGB levels (the
/// largest of the three channels per pixel).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LevelError {
    /// Fraction of pixels within 2 levels.
    pub within_2: f64,
    /// 99th percentile of the difference, levels.
    pub p99: u8,
    pub max: u8,
    /// PSNR over the three channels, dB.
    pub psnr_db: f64,
    pub compared: usize,
}

/// Compares `rgba` (RGBA8, `width` pixels a row) with `reference` at `pixels`.
pub fn compare(
    rgba: &[u8],
    width: u32,
    pixels: &[(u32, u32)],
    reference: &[[u8; 3]],
) -> LevelError {
    let mut diffs: Vec<u8> = Vec::with_capacity(pixels.len());
    let mut squared = 0.0;
    for (&(x, y), want) in pixels.iter().zip(reference) {
        let at = (y as usize * width as usize + x as usize) * 4;
        let got = &rgba[at..at + 3];
        let mut worst = 0u8;
        for c in 0..3 {
            let d = got[c].abs_diff(want[c]);
            worst = worst.max(d);
            squared += f64::from(d) * f64::from(d);
        }
        diffs.push(worst);
    }
    diffs.sort_unstable();
    let n = diffs.len().max(1);
    let mse = squared / (3 * n) as f64;
    LevelError {
        within_2: diffs.iter().filter(|&&d| d <= 2).count() as f64 / n as f64,
        p99: diffs
            .get(((n as f64 * 0.99).ceil() as usize).saturating_sub(1))
            .copied()
            .unwrap_or(0),
        max: diffs.last().copied().unwrap_or(0),
        psnr_db: if mse == 0.0 {
            f64::INFINITY
        } else {
            10.0 * (255.0 * 255.0 / mse).log10()
        },
        compared: diffs.len(),
    }
}

/// The dome of `mrdome render --dome` and `mrdome bench dome`: the default scene's 210-degree
/// view from low beside the bunny, where it shows both the bunny and the sky.
pub fn view_dome(size: u32) -> DomeConfig {
    DomeConfig {
        size,
        fov_degrees: 210.0,
        eye: [0.0, 0.385, 2.0],
        ..DomeConfig::default()
    }
}

/// `mrdome render --dome`'s settings.
#[derive(Debug, Clone, clap::Args)]
pub struct DomeArgs {
    /// Write a domemaster rather than a pinhole frame.
    #[arg(long)]
    pub dome: bool,
    /// The domemaster's side, pixels (64 to 4096).
    #[arg(long, default_value_t = 1024, requires = "dome")]
    pub dome_size: u32,
    /// The dome's field of view, degrees (180 to 250).
    #[arg(long, default_value_t = 210.0, requires = "dome")]
    pub dome_fov: f64,
    /// The dome's tilt toward the front, degrees.
    #[arg(long, default_value_t = 0.0, requires = "dome")]
    pub dome_tilt: f64,
    /// The dome eye's position, `x,y,z` metres.
    #[arg(long, value_delimiter = ',', default_values_t = [0.0, 0.385, 2.0], requires = "dome")]
    pub dome_eye: Vec<f32>,
    /// The cube faces' side, pixels [default: the domemaster's angular resolution].
    #[arg(long, requires = "dome")]
    pub dome_face: Option<u32>,
}

impl Default for DomeArgs {
    /// No dome, and the flags' defaults.
    fn default() -> Self {
        let dome = view_dome(1024);
        Self {
            dome: false,
            dome_size: dome.size,
            dome_fov: dome.fov_degrees,
            dome_tilt: dome.tilt_degrees,
            dome_eye: dome.eye.to_vec(),
            dome_face: None,
        }
    }
}

impl DomeArgs {
    /// The dome these flags describe.
    ///
    /// # Errors
    /// An eye of other than three numbers.
    pub fn config(&self) -> anyhow::Result<DomeConfig> {
        let [x, y, z] = self.dome_eye[..] else {
            anyhow::bail!(
                "--dome-eye takes three numbers, x,y,z in metres, not {:?}",
                self.dome_eye
            );
        };
        Ok(DomeConfig {
            size: self.dome_size,
            fov_degrees: self.dome_fov,
            tilt_degrees: self.dome_tilt,
            eye: [x, y, z],
            ..DomeConfig::default()
        })
    }
}

/// Writes the domemaster of `scene` with the dome of `args` to `out`.
///
/// # Errors
/// Settings out of range, no GPU, or a PNG that cannot be written.
pub fn render_png(scene: &Scene, args: &DomeArgs, out: &std::path::Path) -> anyhow::Result<()> {
    let dome = args.config()?;
    dome.domemaster().map_err(anyhow::Error::msg)?;
    let face = args.dome_face.unwrap_or_else(|| face_size(&dome, u32::MAX));
    let gpu = Gpu::new_headless()?;
    let mut renderer = Renderer::new(&gpu, scene)?;
    let mut dome_render = DomeRender::new(&renderer, &dome, face)?;
    let mut rgba = Vec::new();
    let times = dome_render.frame(&mut renderer, &mut rgba)?;
    let [width, height] = dome_render.warp().output();
    codec::encode_png(out, &rgba, width, height)?;
    println!(
        "{}: {width}x{height} domemaster ({} degrees) of scene {:?} from {:?}, faces {face} px, on {} \
         (faces {:.1} ms, warp {:.1} ms)",
        out.display(),
        dome.fov_degrees,
        scene.name,
        dome.eye,
        gpu.adapter_info().name,
        times.faces.as_secs_f64() * 1e3,
        times.warp.as_secs_f64() * 1e3
    );
    Ok(())
}

/// `mrdome bench dome`'s options.
#[derive(Debug, clap::Args)]
pub struct DomeBenchArgs {
    /// Scene to render (direct light only: the ray-cast reference models no environment).
    #[arg(long, value_name = "FILE", default_value = "scenes/demo-dome.json")]
    pub scene: PathBuf,
    /// Domemaster sides to time.
    #[arg(long, value_delimiter = ',', default_values_t = [1024, 2048, 4096])]
    pub sizes: Vec<u32>,
    /// The dome's field of view, degrees (180 to 250): four faces up to 180, five beyond.
    #[arg(long, default_value_t = 210.0)]
    pub fov: f64,
    /// Cube-face sides to time at each size.
    #[arg(long, value_delimiter = ',', default_values_t = [256, 512, 1024, 2048])]
    pub faces: Vec<u32>,
    /// Timed frames per row (after one untimed).
    #[arg(long, default_value_t = 3)]
    pub frames: usize,
    /// The error is measured at an even grid of this many pixels a side.
    #[arg(long, default_value_t = 512)]
    pub grid: u32,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Also draw the speed-against-error curves into this PNG.
    #[arg(long, value_name = "FILE.png")]
    pub plot: Option<PathBuf>,
}

/// One row: a domemaster side and face side, median times, and the error.
#[derive(Debug, Clone, Serialize)]
pub struct DomeRow {
    pub size: u32,
    pub face: u32,
    /// What the dome's angular resolution asks for (2 size / fov, before any cap).
    pub wanted_face: u32,
    /// How many faces the dome needs.
    pub face_count: usize,
    pub faces_ms: f64,
    pub warp_ms: f64,
    pub encode_ms: f64,
    pub jpeg_bytes: usize,
    pub error: LevelError,
}

/// The whole run.
#[derive(Debug, Clone, Serialize)]
pub struct DomeBenchReport {
    pub adapter: String,
    pub scene: String,
    pub fov_degrees: f64,
    pub rows: Vec<DomeRow>,
}

/// Measures every row of `args`.
///
/// # Errors
/// An unreadable scene, no GPU, or a size the GPU refuses.
pub fn measure(args: &DomeBenchArgs) -> anyhow::Result<DomeBenchReport> {
    let scene = Scene::load(&args.scene)?;
    let gpu = Gpu::new_headless()?;
    let mut renderer = Renderer::new(&gpu, &scene)?;
    let mut codec = JpegCodec::new()?;
    let mut rows = Vec::new();
    for &size in &args.sizes {
        let dome = DomeConfig {
            fov_degrees: args.fov,
            ..view_dome(size)
        };
        dome.domemaster().map_err(anyhow::Error::msg)?;
        let pixels = sample_pixels(size, size, args.grid);
        eprintln!("dome {size}: ray-casting {} reference pixels", pixels.len());
        let truth = reference(&scene, &dome, &pixels)?;
        let wanted = (2.0 * f64::from(size) / dome.fov_degrees.to_radians()).ceil() as u32;
        for &face in &args.faces {
            eprintln!("dome {size}, faces {face}");
            let mut dome_render = DomeRender::new(&renderer, &dome, face)?;
            let mut rgba = Vec::new();
            let mut jpeg = Vec::new();
            dome_render.frame(&mut renderer, &mut rgba)?;
            let (mut faces, mut warps, mut encodes) = (Vec::new(), Vec::new(), Vec::new());
            for _ in 0..args.frames.max(1) {
                let times = dome_render.frame(&mut renderer, &mut rgba)?;
                let started = Instant::now();
                codec.encode_rgba(&rgba, size, size, 85, &mut jpeg)?;
                encodes.push(started.elapsed().as_secs_f64() * 1e3);
                faces.push(times.faces.as_secs_f64() * 1e3);
                warps.push(times.warp.as_secs_f64() * 1e3);
            }
            let median = |v: Vec<f64>| crate::bench::median(v).unwrap_or(f64::NAN);
            rows.push(DomeRow {
                size,
                face,
                wanted_face: wanted,
                face_count: dome_render.order.len(),
                faces_ms: median(faces),
                warp_ms: median(warps),
                encode_ms: median(encodes),
                jpeg_bytes: jpeg.len(),
                error: compare(&rgba, size, &pixels, &truth),
            });
        }
    }
    Ok(DomeBenchReport {
        adapter: gpu.adapter_info().name.clone(),
        scene: scene.name.clone(),
        fov_degrees: args.fov,
        rows,
    })
}

impl DomeBenchReport {
    /// The report as a Markdown table.
    pub fn table(&self) -> String {
        let mut out = format!(
            "dome output of {:?}, {} degrees, on {}; error against the f64 ray-cast at a grid of pixels\n\n\
             | size | faces px (wanted) | faces | faces ms | warp ms | JPEG ms | JPEG KiB | within 2 levels | p99 levels | max | PSNR dB |\n\
             |---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n",
            self.scene, self.fov_degrees, self.adapter
        );
        for r in &self.rows {
            out.push_str(&format!(
                "| {} | {} ({}) | {} | {:.1} | {:.1} | {:.1} | {:.0} | {:.4} | {} | {} | {:.1} |\n",
                r.size,
                r.face,
                r.wanted_face,
                r.face_count,
                r.faces_ms,
                r.warp_ms,
                r.encode_ms,
                r.jpeg_bytes as f64 / 1024.0,
                r.error.within_2,
                r.error.p99,
                r.error.max,
                r.error.psnr_db
            ));
        }
        out
    }

    /// Time against error, one curve per domemaster size over face sizes.
    pub fn panels(&self) -> Vec<Panel> {
        let colors = [[200, 40, 40], [30, 90, 200], [40, 150, 60], [150, 60, 170]];
        let mut sizes: Vec<u32> = self.rows.iter().map(|r| r.size).collect();
        sizes.dedup();
        let series = sizes
            .iter()
            .zip(colors.iter().cycle())
            .map(|(&size, &color)| Series {
                name: format!("{size} px"),
                color,
                points: self
                    .rows
                    .iter()
                    .filter(|r| r.size == size)
                    .map(|r| Point {
                        x: r.faces_ms + r.warp_ms + r.encode_ms,
                        y: (1.0 - r.error.within_2).max(1e-5),
                        label: format!("{}", r.face),
                    })
                    .collect(),
            })
            .collect();
        vec![Panel {
            title: "Dome: frame time against error".into(),
            x_label: "faces + warp + JPEG, ms".into(),
            y_label: "fraction of pixels over 2 levels".into(),
            log_x: true,
            log_y: true,
            series,
        }]
    }
}

/// `mrdome bench dome`.
///
/// # Errors
/// As [`measure`], or when the output cannot be written.
pub fn run_bench(args: &DomeBenchArgs) -> anyhow::Result<()> {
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
    fn samples_cover_small_images_whole_and_large_ones_evenly() {
        assert_eq!(sample_pixels(3, 2, 8).len(), 6);
        let grid = sample_pixels(4096, 4096, 512);
        assert_eq!(grid.len(), 512 * 512);
        assert_eq!(grid[1], (8, 0));
        assert_eq!(grid.last(), Some(&(4088, 4088)));
    }

    #[test]
    fn compare_counts_levels_by_the_worst_channel() {
        let rgba = [10, 20, 30, 255, 100, 100, 100, 255];
        let pixels = [(0, 0), (1, 0)];
        let same = compare(&rgba, 2, &pixels, &[[10, 20, 30], [100, 100, 100]]);
        assert_eq!((same.within_2, same.max), (1.0, 0));
        assert!(same.psnr_db.is_infinite());
        let off = compare(&rgba, 2, &pixels, &[[10, 23, 30], [100, 100, 101]]);
        assert_eq!((off.within_2, off.max, off.p99), (0.5, 3, 3));
    }
}
