//! `mrdome bench sh`: the speed and the error of each SH knob on this machine's CPU.
//!
//! Three CPU tables, each time the median of `--repeats` runs: projection time by probe size (the
//! shipped 256x128 probes and synthetic 1024x512 and 4096x2048 sun-and-sky maps; the per-row
//! Fourier path at orders 2 and 4 and the per-texel reference at order 2); the irradiance error
//! of orders 1 to 4 unwindowed, with the Hanning window W = order + 1 and with the automatic
//! window, per shipped probe, against the exact cosine integral at 400 normals; and transfer
//! precomputation time on the bunny by rays per vertex, against a high-sample reference (the
//! relative RMS of the transfer vectors, and of the outgoing radiance under grace.hdr). A
//! fourth table ([`super::frame_bench`]) is per frame on the GPU: SH against point lights.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use serde::Serialize;

use super::frame_bench::FrameRow;
use crate::plot::{PALETTE, Panel, Point, Series, save};
use mrdome_model::sh::envmap::EnvironmentMap;
use mrdome_model::sh::irradiance::{exact_irradiance, fibonacci_sphere, irradiance_error_against};
use mrdome_model::sh::probes::{load_probes, sun_and_sky};
use mrdome_model::sh::project::{project, project_direct};
use mrdome_model::sh::transfer::{Transfer, TransferParams, relative_rms};
use mrdome_model::sh::window::{self, Window};

#[derive(Debug, clap::Args)]
pub struct ShBenchArgs {
    /// Print one JSON object instead of tables.
    #[arg(long)]
    pub json: bool,
    /// Also draw the speed-against-error curves to this PNG.
    #[arg(long, value_name = "FILE.png")]
    pub plot: Option<PathBuf>,
    /// Folder of .hdr probes.
    #[arg(long, default_value = "../shared/data/probes")]
    pub probes: PathBuf,
    /// Mesh for the transfer table.
    #[arg(long, default_value = "scenes/bunny_small.obj")]
    pub mesh: PathBuf,
    /// Runs per timing (the median is reported).
    #[arg(long, default_value_t = 5)]
    pub repeats: usize,
    /// Rays per vertex of the transfer reference.
    #[arg(long, default_value_t = 4096)]
    pub reference_samples: u32,
    /// Scene of the per-frame table (SH against point lights on the GPU).
    #[arg(long, default_value = "scenes/bunny-table.json")]
    pub scene: PathBuf,
    /// Timed frames per row of the per-frame table.
    #[arg(long, default_value_t = 30)]
    pub frames: usize,
}

#[derive(Debug, Clone, Serialize)]
pub struct ProjectionRow {
    pub probe: String,
    pub width: u32,
    pub height: u32,
    pub order: usize,
    pub method: &'static str,
    pub median_ms: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct WindowRow {
    pub probe: String,
    pub order: usize,
    pub window: String,
    /// Projection plus windowing.
    pub median_ms: f64,
    pub mean_error: f64,
    pub max_error: f64,
    pub min_sh_irradiance: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct TransferRow {
    pub samples: u32,
    pub median_s: f64,
    pub transfer_error: f64,
    pub radiance_error: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct ShBenchReport {
    pub projection: Vec<ProjectionRow>,
    pub windows: Vec<WindowRow>,
    pub transfer_mesh: String,
    pub transfer_vertices: usize,
    pub transfer_reference_samples: u32,
    pub transfer_reference_s: f64,
    pub transfer: Vec<TransferRow>,
    pub per_frame_scene: String,
    pub per_frame: Vec<FrameRow>,
}

fn median_of<T>(
    repeats: usize,
    mut run: impl FnMut() -> anyhow::Result<T>,
) -> anyhow::Result<(f64, T)> {
    let mut times = Vec::with_capacity(repeats.max(1));
    let mut last = None;
    for _ in 0..repeats.max(1) {
        let started = Instant::now();
        let out = run()?;
        times.push(started.elapsed().as_secs_f64());
        last = Some(out);
    }
    times.sort_by(f64::total_cmp);
    let value = last.context("no run")?;
    Ok((times[times.len() / 2], value))
}

/// Runs the benchmark.
///
/// # Errors
/// Missing probes or mesh, or an invalid one.
pub fn measure(args: &ShBenchArgs) -> anyhow::Result<ShBenchReport> {
    let probes = load_probes(&args.probes)?;
    let mut maps: Vec<(String, EnvironmentMap)> = probes.clone();
    for (w, h) in [(1024, 512), (4096, 2048)] {
        let texels = sun_and_sky(w, h, [0.4, 0.6, -0.5], 0.05, 2000.0);
        maps.push((
            format!("synthetic {w}x{h}"),
            EnvironmentMap::new(w, h, texels)?,
        ));
    }
    let mut projection = Vec::new();
    for (name, map) in &maps {
        eprintln!("bench sh: projecting {name}");
        for (order, method) in [(2, "fourier"), (4, "fourier"), (2, "direct")] {
            let (t, _) = median_of(args.repeats, || {
                Ok(if method == "direct" {
                    project_direct(map, order)?
                } else {
                    project(map, order)?
                })
            })?;
            projection.push(ProjectionRow {
                probe: name.clone(),
                width: map.width(),
                height: map.height(),
                order,
                method,
                median_ms: 1e3 * t,
            });
        }
    }

    let normals = fibonacci_sphere(400);
    let mut windows = Vec::new();
    for (name, map) in &probes {
        eprintln!("bench sh: windows on {name}");
        let exact = exact_irradiance(map, &normals);
        for order in 1..=4 {
            for choice in [
                Window::None,
                Window::Hanning {
                    width: order as f64 + 1.0,
                },
                Window::Auto,
            ] {
                let (t, (coeffs, applied)) = median_of(args.repeats, || {
                    Ok(window::apply(choice, &project(map, order)?)?)
                })?;
                let err = irradiance_error_against(&coeffs, &normals, &exact);
                let label = match choice {
                    Window::Auto => format!("auto ({applied})"),
                    _ => applied.to_string(),
                };
                windows.push(WindowRow {
                    probe: name.clone(),
                    order,
                    window: label,
                    median_ms: 1e3 * t,
                    mean_error: err.mean,
                    max_error: err.max,
                    min_sh_irradiance: err.min_sh,
                });
            }
        }
    }

    let mesh = mrdome_model::scene::transfer_mesh_from_obj(&args.mesh)?;
    let lighting = probes
        .iter()
        .find(|(n, _)| n == "grace.hdr")
        .unwrap_or(&probes[0]);
    let lighting = project(&lighting.1, 2)?;
    eprintln!(
        "bench sh: transfer reference, {} rays per vertex",
        args.reference_samples
    );
    let params = |samples| TransferParams {
        samples,
        ..TransferParams::default()
    };
    let started = Instant::now();
    let reference = Transfer::compute(&mesh, &params(args.reference_samples))?;
    let reference_s = started.elapsed().as_secs_f64();
    let mut transfer = Vec::new();
    for samples in [4, 16, 64, 256, 1024] {
        eprintln!("bench sh: transfer, {samples} rays per vertex");
        let repeats = if samples >= 256 {
            args.repeats.min(3)
        } else {
            args.repeats
        };
        let (t, computed) = median_of(repeats, || Ok(Transfer::compute(&mesh, &params(samples))?))?;
        transfer.push(TransferRow {
            samples: computed.samples,
            median_s: t,
            transfer_error: relative_rms(&computed.coefficients, &reference.coefficients),
            radiance_error: radiance_error(&computed, &reference, &lighting),
        });
    }
    let per_frame = super::frame_bench::measure(&args.scene, args.frames)?;
    Ok(ShBenchReport {
        projection,
        windows,
        transfer_mesh: args.mesh.display().to_string(),
        transfer_vertices: reference.len(),
        transfer_reference_samples: reference.samples,
        transfer_reference_s: reference_s,
        transfer,
        per_frame_scene: args.scene.display().to_string(),
        per_frame,
    })
}

/// Relative RMS of the luminance of rho sum L_i T_i (rho = 1) over the vertices.
fn radiance_error(
    t: &Transfer,
    reference: &Transfer,
    lighting: &mrdome_model::sh::ShCoefficients,
) -> f64 {
    let lum = |x: &Transfer, i| {
        mrdome_model::sh::irradiance::luminance(x.radiance(i, lighting, [1.0; 3])) as f32
    };
    let a: Vec<f32> = (0..t.len()).map(|i| lum(t, i)).collect();
    let b: Vec<f32> = (0..reference.len()).map(|i| lum(reference, i)).collect();
    relative_rms(&a, &b)
}

impl ShBenchReport {
    /// The report as aligned text tables.
    pub fn table(&self) -> String {
        let mut s = String::from(
            "projection (median ms)\nprobe                  size        order method     ms\n",
        );
        for r in &self.projection {
            s += &format!(
                "{:<22} {:<11} {:>5} {:<8} {:>9.3}\n",
                r.probe,
                format!("{}x{}", r.width, r.height),
                r.order,
                r.method,
                r.median_ms
            );
        }
        s += "\nirradiance error against the exact cosine integral, 400 normals (luminance)\nprobe        order window                    ms   mean %    max %   min E_sh\n";
        for r in &self.windows {
            s += &format!(
                "{:<12} {:>5} {:<22} {:>7.3} {:>8.3} {:>8.3} {:>10.4}\n",
                r.probe,
                r.order,
                r.window,
                r.median_ms,
                100.0 * r.mean_error,
                100.0 * r.max_error,
                r.min_sh_irradiance
            );
        }
        s += &format!(
            "\ntransfer on {} ({} vertices), reference {} rays per vertex ({:.2} s)\nrays   seconds  transfer err %  radiance err %\n",
            self.transfer_mesh,
            self.transfer_vertices,
            self.transfer_reference_samples,
            self.transfer_reference_s
        );
        for r in &self.transfer {
            s += &format!(
                "{:>5} {:>9.3} {:>15.3} {:>15.3}\n",
                r.samples,
                r.median_s,
                100.0 * r.transfer_error,
                100.0 * r.radiance_error
            );
        }
        s += &format!(
            "\nper frame on the GPU: {} at 1280x720, render stage (median ms) against the irradiance error\nbasis          lights  render ms   mean %    max %\n",
            self.per_frame_scene
        );
        let pct = |e: Option<f64>| e.map_or("-".to_string(), |e| format!("{:.3}", 100.0 * e));
        for r in &self.per_frame {
            s += &format!(
                "{:<14} {:>6} {:>10.3} {:>8} {:>8}\n",
                r.basis,
                r.lights,
                r.render_ms,
                pct(r.mean_error),
                pct(r.max_error)
            );
        }
        s
    }

    /// The speed-against-error charts: SH (time vs mean irradiance error, one curve per probe
    /// and window over orders 1 to 4) and transfer (time vs error).
    pub fn panels(&self) -> Vec<Panel> {
        let mut sh = Vec::new();
        let mut names: Vec<&str> = self.windows.iter().map(|r| r.probe.as_str()).collect();
        names.dedup();
        for (k, probe) in names.iter().enumerate() {
            for (kind, prefix) in [("none", "none"), ("auto", "auto")] {
                let points = self
                    .windows
                    .iter()
                    .filter(|r| r.probe == *probe && r.window.starts_with(prefix))
                    .map(|r| Point::at(r.median_ms, 100.0 * r.mean_error))
                    .collect();
                let stem = probe.trim_end_matches(".hdr");
                let base = PALETTE[k % PALETTE.len()];
                // The automatic window's curve in a lighter shade of the probe's colour.
                let color = if kind == "auto" {
                    base.map(|c| c / 2 + 128)
                } else {
                    base
                };
                sh.push(Series {
                    name: format!("{stem} {kind}"),
                    color,
                    points,
                });
            }
        }
        let transfer = vec![
            Series {
                name: "transfer".into(),
                color: PALETTE[0],
                points: self
                    .transfer
                    .iter()
                    .map(|r| Point::at(r.median_s, 100.0 * r.transfer_error))
                    .collect(),
            },
            Series {
                name: "radiance".into(),
                color: PALETTE[1],
                points: self
                    .transfer
                    .iter()
                    .map(|r| Point::at(r.median_s, 100.0 * r.radiance_error))
                    .collect(),
            },
        ];
        vec![
            Panel {
                title: "SH orders 1-4: projection+window time vs irradiance error".into(),
                x_label: "ms".into(),
                y_label: "mean error %".into(),
                log_x: true,
                log_y: true,
                series: sh,
            },
            Panel {
                title: "Per frame: SH against point lights".into(),
                x_label: "render ms".into(),
                y_label: "mean error %".into(),
                log_x: false,
                log_y: true,
                series: self
                    .per_frame
                    .iter()
                    .filter_map(|r| Some((r, r.mean_error?)))
                    .enumerate()
                    .map(|(k, (r, e))| Series {
                        name: format!("{} {}", r.basis, r.lights),
                        color: PALETTE[k % PALETTE.len()],
                        points: vec![Point::at(r.render_ms, 100.0 * e)],
                    })
                    .collect(),
            },
            Panel {
                title: "Bunny transfer: time vs error".into(),
                x_label: "seconds".into(),
                y_label: "relative RMS %".into(),
                log_x: true,
                log_y: true,
                series: transfer,
            },
        ]
    }
}

/// `mrdome bench sh`: runs [`measure`], prints the tables or JSON, draws the PNG if asked.
///
/// # Errors
/// As [`measure`], or when the output cannot be written.
pub fn run(args: &ShBenchArgs) -> anyhow::Result<()> {
    let report = measure(args)?;
    if let Some(path) = &args.plot {
        save(&report.panels(), path).with_context(|| format!("cannot write {}", path.display()))?;
    }
    crate::bench::print_report(&report, args.json, || report.table())
}
