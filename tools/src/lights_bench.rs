//! `mrdome bench lights`: what shadow maps cost per frame against how far they are from the
//! ray-traced reference, by map size (256 to 2048 texels a side) and PCF grid (1, 4 or 16
//! bilinear comparisons).
//!
//! Each row renders the scene (`scenes/three-lights.json`: the bunny and a box on a floor under
//! a shadowed sun, a shadowed spot and an unshadowed point light) through the server's frame
//! path, `Renderer::render_frame`, without a camera frame; the time is the median render
//! stage. The error is against [`mrdome_model::raytrace`] (hard shadows, f64) on the same view: mean
//! absolute error of linear radiance away from shadow edges, and over the band of pixels
//! along them, where the map's resolution, filtering and bias show. A second table lights
//! the fire scene (`scenes/fire.json`, its real floor made virtual so the reference can see
//! it) with 1 to 16 light groups, against the ray tracer lit by one light per particle. A
//! third measures what redrawing shadow maps every frame costs (`scenes/flashlight.json` at
//! its viewpoint): maps drawn once, the flashlight moving every frame as a user's does, and
//! people walking in its beam, whose cards are drawn into the maps.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use serde::Serialize;

use crate::plot::{Panel, Point, Series};
use mrdome_model::lights::ShadowSettings;
use mrdome_model::raytrace::{FrameError, Reference, compare};
use mrdome_model::scene::Scene;
use mrdome_render::{Gpu, Renderer, TransferRequest};

const SIZES: [u32; 4] = [256, 512, 1024, 2048];
const GRIDS: [u32; 3] = [1, 2, 4];
const WARM_UP_FRAMES: usize = 5;

#[derive(Debug, clap::Args)]
pub struct LightsBenchArgs {
    /// Timed frames per row.
    #[arg(long, default_value_t = 30)]
    pub frames: usize,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Also draw the speed-against-error curves into this PNG.
    #[arg(long, value_name = "FILE.png")]
    pub plot: Option<PathBuf>,
    /// Scene to render (direct light only: no environment).
    #[arg(long, value_name = "FILE", default_value = "scenes/three-lights.json")]
    pub scene: PathBuf,
    /// Scene with a fire for the light-group rows (its phantoms become a virtual floor).
    #[arg(long, value_name = "FILE", default_value = "scenes/fire.json")]
    pub fire_scene: PathBuf,
    /// Scene with a shadowed virtual spot for the redraw rows (its first light moves).
    #[arg(long, value_name = "FILE", default_value = "scenes/flashlight.json")]
    pub redraw_scene: PathBuf,
}

/// One redraw row: what changes every frame, the median render stage and the shadow-map
/// layers drawn per frame.
#[derive(Debug, Clone, Serialize)]
pub struct RedrawRow {
    pub case: String,
    pub render_ms: f64,
    pub layers_per_frame: f64,
}

/// One fire row: the fire lit as `groups` point lights, against one light per particle.
#[derive(Debug, Clone, Serialize)]
pub struct FireRow {
    pub groups: usize,
    pub render_ms: f64,
    /// Median CPU time of `Renderer::advance_fire` (particles, regrouping, the lights'
    /// upload), which the render thread runs before every user's frame.
    pub advance_ms: f64,
    pub error: FrameError,
}

#[derive(Debug, Clone, Serialize)]
pub struct LightsBenchRow {
    pub map_size: u32,
    /// Bilinear comparisons per lookup.
    pub pcf_taps: u32,
    pub render_ms: f64,
    pub error: FrameError,
}

#[derive(Debug, Clone, Serialize)]
pub struct LightsBenchReport {
    pub adapter: String,
    pub scene: String,
    pub width: u32,
    pub height: u32,
    pub frames: usize,
    pub reference_s: f64,
    pub rows: Vec<LightsBenchRow>,
    pub fire_particles: usize,
    pub fire: Vec<FireRow>,
    pub redraw_scene: String,
    pub redraw_size: [u32; 2],
    pub redraw: Vec<RedrawRow>,
}

/// Runs every row.
///
/// # Errors
/// No GPU, a scene that does not load or has environment light, or a frame that fails.
pub fn measure(args: &LightsBenchArgs) -> anyhow::Result<LightsBenchReport> {
    let base = Scene::load(&args.scene)?;
    let (width, height) = base.viewpoint_size();
    let pose = base.default_pose(width, height);
    eprintln!("bench lights: ray-traced reference at {width}x{height}");
    let started = Instant::now();
    let reference = Reference::new(&base)?.render(&pose, width, height);
    let reference_s = started.elapsed().as_secs_f64();
    let gpu = Gpu::new_headless()?;
    let mut rows = Vec::new();
    for map_size in SIZES {
        for grid in GRIDS {
            let mut scene = base.clone();
            scene.shadow_settings = ShadowSettings {
                size: map_size,
                pcf_grid: grid,
                ..ShadowSettings::default()
            };
            let mut renderer = Renderer::new(&gpu, &scene)?;
            let (render_ms, render) =
                timed_frames(&mut renderer, &pose, (width, height), args.frames)?;
            rows.push(LightsBenchRow {
                map_size,
                pcf_taps: grid * grid,
                render_ms,
                error: compare(&reference, &render, width),
            });
            eprint!("\rbench lights: map {map_size}, {} taps   ", grid * grid);
        }
    }
    eprintln!();
    let (fire_particles, fire) = measure_fire(args, &gpu)?;
    let redraw_base = Scene::load(&args.redraw_scene)?;
    let redraw_size = redraw_base.viewpoint_size();
    let redraw = measure_redraw(&redraw_base, &gpu, args.frames)?;
    Ok(LightsBenchReport {
        adapter: gpu.adapter_info().name.clone(),
        scene: base.name.clone(),
        width,
        height,
        frames: args.frames,
        reference_s,
        rows,
        fire_particles,
        fire,
        redraw_scene: redraw_base.name.clone(),
        redraw_size: [redraw_size.0, redraw_size.1],
        redraw,
    })
}

/// What redrawing the shadow maps costs: `scene` (its first light a shadowed spot) from its
/// viewpoint, with the maps drawn once; with the spot moving every frame (a user's
/// flashlight); and with two people walking across its beam 0.7 m and 2.3 m in front of it
/// (their cards in the map, which they fill the nearer they are).
fn measure_redraw(scene: &Scene, gpu: &Gpu, frames: usize) -> anyhow::Result<Vec<RedrawRow>> {
    use mrdome_model::imposter::Card;
    use mrdome_protocol::LightSpec;
    use mrdome_render::Frame;
    use mrdome_render::imposter_pass::BODY_LAYER;
    use mrdome_render::{Imposter, People};
    let (width, height) = scene.viewpoint_size();
    let pose = scene.default_pose(width, height);
    let Some(LightSpec::Spot {
        position: spot_at, ..
    }) = scene.light_specs.first().cloned()
    else {
        anyhow::bail!("{}: its first light is not a spot", scene.name);
    };
    // (case, the spot moves, the people's distance in z from the spot)
    let cases = [
        ("maps drawn once", false, None),
        ("flashlight moving", true, None),
        ("2 people, 0.7 m off", false, Some(0.7)),
        ("2 people, 2.3 m off", false, Some(2.3)),
    ];
    // Every frame that moves them redraws the maps (sessions limit it to `people_hz`).
    let mut scene = scene.clone();
    scene.shadow_settings.people_hz = 0.0;
    // One renderer per case, their frames interleaved, so that every case sees the same
    // machine (these machines are shared: time alone changes a row by a third).
    let mut runs = Vec::new();
    for _ in cases {
        let renderer = Renderer::new(gpu, &scene)?;
        let targets = renderer.targets(width, height)?;
        runs.push((renderer, targets, Vec::new(), 0usize));
    }
    let mut out = Vec::new();
    for i in 0..WARM_UP_FRAMES + frames.max(1) {
        let step = i as f32 * 0.01;
        for ((_, moves, people_at), (renderer, targets, times, layers)) in
            cases.iter().zip(&mut runs)
        {
            if *moves {
                let mut lights = scene.light_specs.clone();
                if let Some(LightSpec::Spot { position, .. }) = lights.first_mut() {
                    *position = [spot_at[0] + 0.1 * step.sin(), spot_at[1], spot_at[2]];
                }
                renderer.set_scene_lights(&lights)?;
            }
            // Walking side to side, one of them in the beam.
            let casters: Vec<Imposter> = people_at
                .map(|dz| {
                    let z = f64::from(spot_at[2]) - dz;
                    [-0.9f64, 0.15]
                        .iter()
                        .map(|&x| Imposter {
                            card: Card::facing(
                                [x + 0.2 * f64::from(step).sin(), 1.6, z],
                                0.0,
                                [0.0, 1.6, 3.0],
                            ),
                            layer: BODY_LAYER,
                        })
                        .collect()
                })
                .unwrap_or_default();
            let frame = Frame {
                camera_rgba: None,
                pose: &pose,
                keyer: None,
                people: People {
                    imposters: &[],
                    captures: &[],
                    casters: &casters,
                    seen_at: None,
                },
                transfer: &TransferRequest::OFF,
            };
            let report = renderer
                .render_user_frame(targets, &frame, &mut out)
                .context("rendering a frame")?;
            if i >= WARM_UP_FRAMES {
                times.push(report.timings.render);
                *layers += report.shadow_layers_drawn;
            }
        }
        eprint!("\rbench lights: redraw, frame {i}   ");
    }
    eprintln!();
    Ok(cases
        .iter()
        .zip(runs)
        .map(|((case, ..), (_, _, mut times, layers))| {
            times.sort();
            RedrawRow {
                case: (*case).into(),
                render_ms: times[times.len() / 2].as_secs_f64() * 1e3,
                layers_per_frame: layers as f64 / times.len() as f64,
            }
        })
        .collect())
}

/// The median render stage (ms) of `frames` frames from `pose` without a camera frame, after
/// the warm-up, and the last frame's render (linear rgb and coverage).
fn timed_frames(
    renderer: &mut Renderer,
    pose: &mrdome_protocol::Pose,
    (width, height): (u32, u32),
    frames: usize,
) -> anyhow::Result<(f64, Vec<[f64; 4]>)> {
    let mut targets = renderer.targets(width, height)?;
    let mut out = Vec::new();
    let mut times: Vec<Duration> = Vec::new();
    for i in 0..WARM_UP_FRAMES + frames.max(1) {
        let report = renderer
            .render_frame(
                &mut targets,
                None,
                pose,
                None,
                &TransferRequest::OFF,
                &mut out,
            )
            .context("rendering a frame")?;
        if i >= WARM_UP_FRAMES {
            times.push(report.timings.render);
        }
    }
    times.sort();
    let render = renderer
        .read_render(&targets)?
        .iter()
        .map(|p| p.map(f64::from))
        .collect();
    Ok((times[times.len() / 2].as_secs_f64() * 1e3, render))
}

/// The fire scene with its phantoms replaced by a virtual floor (the reference renders meshes
/// only), at 1, 2, 4, 8 and 16 light groups, each against the ray tracer lit by one point
/// light per particle, at the same moment (t = 1 s). Pixels inside the flames' screen box are
/// left out: the sprites are not light the reference models.
fn measure_fire(args: &LightsBenchArgs, gpu: &Gpu) -> anyhow::Result<(usize, Vec<FireRow>)> {
    const T: f64 = 1.0;
    let text = std::fs::read_to_string(&args.fire_scene)
        .with_context(|| format!("reading {}", args.fire_scene.display()))?;
    let mut json: serde_json::Value = serde_json::from_str(&text)?;
    if let Some(o) = json.as_object_mut() {
        o.remove("phantoms");
        o.remove("environment");
    }
    if let Some(meshes) = json["meshes"].as_array_mut() {
        meshes.push(serde_json::json!({
            "id": "floor", "obj": "floor.obj", "albedo": [0.45, 0.42, 0.4], "scale": 3.0
        }));
    }
    let base_dir = args
        .fire_scene
        .parent()
        .unwrap_or(std::path::Path::new("."));
    let mut rows = Vec::new();
    let mut particles_count = 0;
    for groups in [1usize, 2, 4, 8, 16] {
        json["fire"]["groups"] = groups.into();
        let scene = Scene::from_json_str(&json.to_string(), base_dir)?;
        let settings = scene.fire.context("the fire scene has no fire")?;
        particles_count = settings.particles;
        let (width, height) = (640, 480);
        let pose = scene.default_pose(width, height);
        let mut renderer = Renderer::new(gpu, &scene)?;
        // The fire's groups settle from their starting centres over a few frames.
        let mut advance = Vec::new();
        for f in 0..10 {
            let started = Instant::now();
            renderer.advance_fire(T * f64::from(f) / 9.0)?;
            advance.push(started.elapsed());
        }
        advance.sort();
        let advance_ms = advance[advance.len() / 2].as_secs_f64() * 1e3;
        let (render_ms, render) = timed_frames(&mut renderer, &pose, (width, height), args.frames)?;
        let fire = mrdome_model::fire::Fire::new(settings);
        let mut lit = scene.clone();
        let own = lit.lights.len() - groups;
        lit.lights.truncate(own);
        lit.lights.extend(fire.particle_lights(&fire.particles(T)));
        let mut reference = Reference::new(&lit)?.render(&pose, width, height);
        // Leave out the flames' screen box.
        let p = settings.position;
        let (r, h) = (2.0 * settings.radius, 1.6 * settings.height);
        let mut projected: Vec<[f64; 2]> = Vec::new();
        for dx in [-r, r] {
            for dz in [-r, r] {
                for dy in [0.0, h] {
                    projected.extend(pose.project([p[0] + dx, p[1] + dy, p[2] + dz]));
                }
            }
        }
        let (x0, x1) = projected
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), q| {
                (a.min(q[0]), b.max(q[0]))
            });
        let (y0, y1) = projected
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), q| {
                (a.min(q[1]), b.max(q[1]))
            });
        for (i, sample) in reference.iter_mut().enumerate() {
            let (x, y) = (f64::from(i as u32 % width), f64::from(i as u32 / width));
            if x >= x0 - 2.0 && x <= x1 + 2.0 && y >= y0 - 2.0 && y <= y1 + 2.0 {
                *sample = None;
            }
        }
        rows.push(FireRow {
            groups,
            render_ms,
            advance_ms,
            error: compare(&reference, &render, width),
        });
        eprint!("\rbench lights: fire, {groups} groups   ");
    }
    eprintln!();
    Ok((particles_count, rows))
}

impl LightsBenchReport {
    pub fn table(&self) -> String {
        let mut s = format!(
            "mrdome bench lights: scene {:?} at {}x{}, {} frames per row\nadapter: {}\nreference: ray traced in {:.2} s\n\n",
            self.scene, self.width, self.height, self.frames, self.adapter, self.reference_s
        );
        s += "map   taps  render ms    MAE away   MAE edges  within 2 %\n";
        for r in &self.rows {
            s += &format!(
                "{:>4} {:>6} {:>10.3} {:>11.2e} {:>11.2e} {:>10.4}\n",
                r.map_size,
                r.pcf_taps,
                r.render_ms,
                r.error.mean_abs,
                r.error.edge_mean_abs,
                r.error.within
            );
        }
        s += &format!(
            "\nfire ({} particles) lit as k point lights, against one light per particle\ngroups  render ms  advance ms    MAE away  within 2 %\n",
            self.fire_particles
        );
        for r in &self.fire {
            s += &format!(
                "{:>6} {:>10.3} {:>11.3} {:>11.2e} {:>10.4}\n",
                r.groups, r.render_ms, r.advance_ms, r.error.mean_abs, r.error.within
            );
        }
        s += &format!(
            "\nshadow maps redrawn every frame: scene {:?} at {}x{}\ncase                 render ms  layers drawn per frame\n",
            self.redraw_scene, self.redraw_size[0], self.redraw_size[1]
        );
        for r in &self.redraw {
            s += &format!(
                "{:<20} {:>9.3} {:>23.2}\n",
                r.case, r.render_ms, r.layers_per_frame
            );
        }
        s
    }

    /// Time against the shadow-edge error, one curve per PCF grid over map sizes.
    pub fn panels(&self) -> Vec<Panel> {
        let colors = [[200, 40, 40], [30, 90, 200], [40, 150, 60]];
        let series = GRIDS
            .iter()
            .zip(colors)
            .map(|(grid, color)| Series {
                name: format!("{} taps", grid * grid),
                color,
                points: self
                    .rows
                    .iter()
                    .filter(|r| r.pcf_taps == grid * grid)
                    .map(|r| Point {
                        x: r.render_ms,
                        y: r.error.edge_mean_abs,
                        label: format!("{}", r.map_size),
                    })
                    .collect(),
            })
            .collect();
        let fire = Series {
            name: "fire groups".into(),
            color: [230, 120, 20],
            points: self
                .fire
                .iter()
                .map(|r| Point {
                    x: r.render_ms,
                    y: r.error.mean_abs.max(1e-9),
                    label: format!("k{}", r.groups),
                })
                .collect(),
        };
        vec![
            Panel {
                title: "Shadow maps: time against error along shadow edges".into(),
                x_label: "render ms per frame".into(),
                y_label: "MAE of linear radiance at edges".into(),
                log_x: false,
                log_y: true,
                series,
            },
            Panel {
                title: "Fire: k point lights against one per particle".into(),
                x_label: "render ms per frame".into(),
                y_label: "MAE of linear radiance".into(),
                log_x: false,
                log_y: true,
                series: vec![fire],
            },
        ]
    }
}

/// `mrdome bench lights`: runs [`measure`], prints the report and draws the plot.
///
/// # Errors
/// As [`measure`], or when the output cannot be written.
pub fn run(args: &LightsBenchArgs) -> anyhow::Result<()> {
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
    fn the_report_prints_every_row_and_draws_a_curve_per_grid() {
        let error = |edge| FrameError {
            mean_abs: 1e-4,
            edge_mean_abs: edge,
            within: 0.999,
            compared: 1000,
            edge_pixels: 50,
        };
        let rows = SIZES
            .iter()
            .flat_map(|&map_size| {
                GRIDS.iter().map(move |&g| LightsBenchRow {
                    map_size,
                    pcf_taps: g * g,
                    render_ms: 10.0 + f64::from(g),
                    error: error(1.0 / f64::from(map_size)),
                })
            })
            .collect();
        let report = LightsBenchReport {
            adapter: "test".into(),
            scene: "three".into(),
            width: 64,
            height: 48,
            frames: 1,
            reference_s: 0.1,
            rows,
            fire_particles: 400,
            fire: [1, 2, 4]
                .map(|groups| FireRow {
                    groups,
                    render_ms: 5.0,
                    advance_ms: 0.1,
                    error: error(0.01),
                })
                .to_vec(),
            redraw_scene: "flashlight".into(),
            redraw_size: [64, 48],
            redraw: vec![RedrawRow {
                case: "flashlight moving".into(),
                render_ms: 3.0,
                layers_per_frame: 1.0,
            }],
        };
        let table = report.table();
        assert!(table.contains("flashlight moving"), "{table}");
        assert_eq!(table.lines().filter(|l| l.starts_with("2048")).count(), 3);
        assert_eq!(
            table
                .lines()
                .filter(|l| l.trim_start().starts_with("4 "))
                .count(),
            1
        );
        let panels = report.panels();
        assert_eq!(panels[0].series.len(), 3);
        assert_eq!(panels[1].series[0].points.len(), 3);
        assert!(
            panels[0]
                .series
                .iter()
                .all(|s| s.points.len() == SIZES.len())
        );
    }
}
