//! The per-frame table of `mrdome bench sh`: what each way of drawing the environment's light
//! costs the renderer per frame, against how far its irradiance is from the probe's.
//!
//! Each row is the bunny-on-the-table scene with its `environment` block changed (no
//! environment; SH with precomputed transfer; SH as per-fragment E(n); the point basis with 1
//! to 8 shadowed lights; points plus SH), rendered through the server's own frame path at
//! 1280x720 over a grey camera frame: the median of the render stage over the timed frames.
//! The error is the irradiance of that representation (SH by band convolution plus the lights,
//! unshadowed) against the exact cosine integral of the probe at 400 normals, on luminance:
//! mean |E - E_exact| / mean E_exact and max |E - E_exact| / max E_exact.

use std::path::Path;
use std::time::Duration;

use anyhow::Context;
use serde::Serialize;

use mrdome_model::scene::Scene;
use mrdome_model::sh::envmap::EnvironmentMap;
use mrdome_model::sh::irradiance::{exact_irradiance, fibonacci_sphere, irradiance, luminance};
use mrdome_render::{Gpu, Renderer, TransferRequest};

const WIDTH: u32 = 1280;
const HEIGHT: u32 = 720;
const WARM_UP_FRAMES: usize = 5;

#[derive(Debug, Clone, Serialize)]
pub struct FrameRow {
    /// How the environment is drawn.
    pub basis: String,
    /// Directional lights drawn (each with a shadow map).
    pub lights: usize,
    /// Median render stage, ms.
    pub render_ms: f64,
    /// Irradiance error against the probe (`None` without environment light).
    pub mean_error: Option<f64>,
    pub max_error: Option<f64>,
}

/// The rows, from the scene file at `scene_path` (its environment's probe is the one
/// measured against).
///
/// # Errors
/// No GPU, a scene that does not load, or a frame that fails.
pub fn measure(scene_path: &Path, frames: usize) -> anyhow::Result<Vec<FrameRow>> {
    let text = std::fs::read_to_string(scene_path)
        .with_context(|| format!("reading {}", scene_path.display()))?;
    let base: serde_json::Value = serde_json::from_str(&text)?;
    let base_dir = scene_path.parent().unwrap_or(Path::new("."));
    let probe_path = base["environment"]["probe"]
        .as_str()
        .context("the scene's environment needs a probe")?;
    let map = EnvironmentMap::load_hdr(&base_dir.join(probe_path))?;
    let normals = fibonacci_sphere(400);
    let exact = exact_irradiance(&map, &normals);
    let gpu = Gpu::new_headless()?;
    let variants: Vec<(String, Option<serde_json::Value>)> = {
        let env = |patch: serde_json::Value| {
            let mut e = base["environment"].clone();
            for (k, v) in patch.as_object().into_iter().flatten() {
                e[k] = v.clone();
            }
            Some(e)
        };
        let mut v = vec![
            ("none".to_string(), None),
            ("SH, transfer".into(), env(serde_json::json!({}))),
            (
                "SH, E(n)".into(),
                env(serde_json::json!({"transfer_samples": 0})),
            ),
        ];
        for n in [1, 2, 4, 8] {
            v.push((
                "points".into(),
                env(serde_json::json!({"basis": "points", "lights": n})),
            ));
        }
        v.push((
            "points+SH".into(),
            env(serde_json::json!({"basis": "points+sh", "lights": 4})),
        ));
        v
    };
    let mut rows = Vec::new();
    for (basis, environment) in variants {
        let mut json = base.clone();
        match &environment {
            Some(e) => json["environment"] = e.clone(),
            None => {
                if let Some(o) = json.as_object_mut() {
                    o.remove("environment");
                }
            }
        }
        let scene = Scene::from_json_str(&json.to_string(), base_dir)?;
        let lights = scene.lights.len();
        eprintln!("bench sh: per-frame, {basis} ({lights} lights)");
        let error = match scene.environment.as_ref() {
            None => None,
            Some(env) => {
                let radiance =
                    mrdome_model::sh::ShCoefficients::new(env.order, env.radiance.clone())?;
                let at = |n: [f64; 3]| {
                    let mut e = irradiance(&radiance, n);
                    for l in &env.point_lights {
                        let d = l.irradiance(n);
                        for c in 0..3 {
                            e[c] += d[c];
                        }
                    }
                    luminance(e)
                };
                Some(relative_errors(&normals, &exact, at))
            }
        };
        let render_ms = median_render_ms(&gpu, &scene, frames)?;
        rows.push(FrameRow {
            basis,
            lights,
            render_ms,
            mean_error: error.map(|e| e.0),
            max_error: error.map(|e| e.1),
        });
    }
    Ok(rows)
}

/// (mean |E - E_exact| / mean E_exact, max |E - E_exact| / max E_exact) on luminance.
fn relative_errors(
    normals: &[[f64; 3]],
    exact: &[[f64; 3]],
    at: impl Fn([f64; 3]) -> f64,
) -> (f64, f64) {
    let (mut diff_sum, mut diff_max, mut sum, mut max) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for (n, e) in normals.iter().zip(exact) {
        let e = luminance(*e);
        let d = (at(*n) - e).abs();
        diff_sum += d;
        diff_max = diff_max.max(d);
        sum += e;
        max = max.max(e);
    }
    (diff_sum / sum.max(1e-300), diff_max / max.max(1e-300))
}

fn median_render_ms(gpu: &Gpu, scene: &Scene, frames: usize) -> anyhow::Result<f64> {
    let mut renderer = Renderer::new(gpu, scene)?;
    let mut targets = renderer.targets(WIDTH, HEIGHT)?;
    let pose = scene.default_pose(WIDTH, HEIGHT);
    let video = [128u8, 128, 128, 255].repeat((WIDTH * HEIGHT) as usize);
    let transfer = TransferRequest::from_settings(&scene.color_transfer);
    let mut out = Vec::new();
    let mut times: Vec<Duration> = Vec::new();
    for i in 0..WARM_UP_FRAMES + frames.max(1) {
        let report =
            renderer.render_frame(&mut targets, Some(&video), &pose, None, &transfer, &mut out)?;
        if i >= WARM_UP_FRAMES {
            times.push(report.timings.render);
        }
    }
    times.sort();
    Ok(times[times.len() / 2].as_secs_f64() * 1e3)
}
