//! `mrdome bench fisheye`: a fisheye camera's frame (its cube faces, the warp through the lens
//! and the composite) timed beside a pinhole frame of the same size and scene in the same run,
//! each against the f64 ray cast of the same pixels through the same lens
//! (`Pose::pixel_ray`, `mrdome_model::raytrace::Reference`), in 8-bit sRGB levels; then, where
//! the scene keys, a keyed fisheye frame of a real room timed without people and with one
//! person's card in view (their depth drawn through the lens).

use std::path::PathBuf;
use std::time::Instant;

use serde::Serialize;

use mrdome_model::chroma_key::{KeyParams, Keyer};
use mrdome_model::color::encode_srgb8;
use mrdome_model::imposter::Card;
use mrdome_model::raytrace::Reference;
use mrdome_model::scene::Scene;
use mrdome_protocol::KeyColor;
use mrdome_protocol::{Intrinsics, Lens, Pose};
use mrdome_render::fisheye::{FisheyeLayout, circle_across_height};
use mrdome_render::imposter_pass::BODY_LAYER;
use mrdome_render::{Frame, Gpu, Imposter, People, Renderer, TransferRequest};

use crate::dome_cmd::{LevelError, compare, sample_pixels};

/// `mrdome bench fisheye`'s options.
#[derive(Debug, clap::Args)]
pub struct FisheyeBenchArgs {
    /// Scene to render (direct light only: the ray-cast reference models no environment).
    #[arg(long, value_name = "FILE", default_value = "scenes/demo-dome.json")]
    pub scene: PathBuf,
    /// Frame size, WIDTHxHEIGHT.
    #[arg(long, default_value = "640x480", value_parser = mrdome_model::scene::parse_frame_size)]
    pub size: (u32, u32),
    /// Timed frames per row (after one untimed, which makes a lens's faces and taps).
    #[arg(long, default_value_t = 10)]
    pub frames: usize,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// One camera: its lens, the faces it drew, its median frame time and its error.
#[derive(Debug, Clone, Serialize)]
pub struct FisheyeRow {
    pub lens: String,
    pub faces: usize,
    /// Side of each face's target, pixels (0 for the pinhole).
    pub face_px: u32,
    pub frame_ms: f64,
    /// `frame_ms` over the pinhole's, measured in the same run.
    pub against_pinhole: f64,
    /// Making the lens's faces and taps, the first frame's extra cost.
    pub first_frame_ms: f64,
    pub error: LevelError,
}

/// A keyed fisheye frame, with or without people in view.
#[derive(Debug, Clone, Serialize)]
pub struct PeopleRow {
    pub case: String,
    pub frame_ms: f64,
    /// `frame_ms` over the frame without people's, measured in the same run.
    pub against_alone: f64,
}

/// The whole run.
#[derive(Debug, Clone, Serialize)]
pub struct FisheyeBenchReport {
    pub adapter: String,
    pub scene: String,
    pub width: u32,
    pub height: u32,
    pub rows: Vec<FisheyeRow>,
    /// Empty where the scene does not key.
    pub people: Vec<PeopleRow>,
}

/// The lenses timed, from the scene's viewpoint: a 60-degree pinhole, then fisheyes whose
/// image circle spans the frame's height.
fn cameras(scene: &Scene, (width, height): (u32, u32)) -> Vec<(String, Pose)> {
    let pinhole = Pose {
        intrinsics: Intrinsics::from_vertical_fov(width, height, 60.0),
        ..scene.default_pose(width, height)
    };
    let fisheye = |lens| circle_across_height(pinhole, width, height, lens);
    vec![
        ("pinhole, 60 degrees vertical".into(), pinhole),
        (
            "equidistant, 180 degrees".into(),
            fisheye(Lens::Equidistant { fov_degrees: 180.0 }),
        ),
        (
            "Kannala-Brandt, 200 degrees".into(),
            fisheye(Lens::KannalaBrandt {
                fov_degrees: 200.0,
                k: [-0.02, 0.003, -0.0005, 0.00002],
            }),
        ),
        (
            "equidistant, 250 degrees".into(),
            fisheye(Lens::Equidistant { fov_degrees: 250.0 }),
        ),
    ]
}

/// The f64 ray cast of `pose`'s frame with no camera frame: what each pixel's ray meets, or
/// the backdrop.
fn reference(scene: &Scene, pose: &Pose, pixels: &[(u32, u32)]) -> anyhow::Result<Vec<[u8; 3]>> {
    let tracer = Reference::new(scene).map_err(|e| anyhow::anyhow!("the ray tracer: {e}"))?;
    let eye = pose.position.map(f64::from);
    Ok(pixels
        .iter()
        .map(|&(x, y)| {
            pose.pixel_ray([f64::from(x) + 0.5, f64::from(y) + 0.5])
                .and_then(|dir| tracer.ray(eye, dir))
                .map_or(scene.backdrop_srgb, |s| s.radiance.map(encode_srgb8))
        })
        .collect())
}

/// Measures every camera of `args`.
///
/// # Errors
/// An unreadable scene, no GPU, or a size the GPU refuses.
pub fn measure(args: &FisheyeBenchArgs) -> anyhow::Result<FisheyeBenchReport> {
    let scene = Scene::load(&args.scene)?;
    let gpu = Gpu::new_headless()?;
    let mut renderer = Renderer::new(&gpu, &scene)?;
    let (width, height) = args.size;
    let pixels = sample_pixels(width, height, width.max(height));
    let mut rows: Vec<FisheyeRow> = Vec::new();
    for (name, pose) in cameras(&scene, args.size) {
        eprintln!("{name}");
        let mut targets = renderer.targets(width, height)?;
        let mut out = Vec::new();
        let started = Instant::now();
        renderer.render(&mut targets, None, &pose, &mut out)?;
        let first = started.elapsed().as_secs_f64() * 1e3;
        let mut times = Vec::new();
        for _ in 0..args.frames.max(1) {
            let started = Instant::now();
            renderer.render(&mut targets, None, &pose, &mut out)?;
            times.push(started.elapsed().as_secs_f64() * 1e3);
        }
        let frame_ms = crate::bench::median(times).unwrap_or(f64::NAN);
        let truth = reference(&scene, &pose, &pixels)?;
        let layout = FisheyeLayout::new(&pose, width, height);
        let pinhole_ms = rows.first().map_or(frame_ms, |r| r.frame_ms);
        rows.push(FisheyeRow {
            lens: name,
            faces: layout.as_ref().map_or(0, FisheyeLayout::face_count),
            face_px: layout.as_ref().map_or(0, FisheyeLayout::target_side),
            frame_ms,
            against_pinhole: frame_ms / pinhole_ms,
            first_frame_ms: first - frame_ms,
            error: compare(&out, width, &pixels, &truth),
        });
    }
    let people = if scene.keying.enabled {
        people_rows(&mut renderer, &scene, args)?
    } else {
        Vec::new()
    };
    Ok(FisheyeBenchReport {
        adapter: gpu.adapter_info().name.clone(),
        scene: scene.name.clone(),
        width,
        height,
        rows,
        people,
    })
}

/// A keyed 180-degree equidistant frame of a room that is all real, without people and with
/// one person standing 2 m ahead (the stock body's card, drawn through the lens), timed frame
/// by frame in turn.
fn people_rows(
    renderer: &mut Renderer,
    scene: &Scene,
    args: &FisheyeBenchArgs,
) -> anyhow::Result<Vec<PeopleRow>> {
    let (width, height) = args.size;
    let (_, pose) = cameras(scene, args.size)
        .into_iter()
        .nth(1)
        .ok_or_else(|| anyhow::anyhow!("no fisheye camera"))?;
    let eye = pose.position.map(f64::from);
    let ahead = pose.rotate_to_world([0.0, 0.0, -2.0]);
    let eyes = [eye[0] + ahead[0], eye[1], eye[2] + ahead[2]];
    let card = Card::facing(eyes, eyes[1] - 1.6, eye);
    let person = [Imposter {
        card,
        layer: BODY_LAYER,
    }];
    let keyer = Keyer::new(KeyColor::new(0, 200, 60), KeyParams::default())
        .map_err(|e| anyhow::anyhow!("the keyer: {e}"))?;
    let video: Vec<u8> = (0..width * height)
        .flat_map(|_| [150, 110, 90, 255])
        .collect();
    let cases = [
        ("keyed, equidistant 180 degrees, no one", &[][..]),
        ("the same, one person 2 m ahead", &person[..]),
    ];
    let frames: Vec<Frame<'_>> = cases
        .iter()
        .map(|(_, imposters)| Frame {
            camera_rgba: Some(&video),
            pose: &pose,
            keyer: Some(&keyer),
            people: People {
                imposters,
                ..People::default()
            },
            transfer: &TransferRequest::OFF,
        })
        .collect();
    let mut targets = Vec::new();
    let mut out = Vec::new();
    for frame in &frames {
        let mut t = renderer.targets(width, height)?;
        renderer.render_user_frame(&mut t, frame, &mut out)?;
        targets.push(t);
    }
    // Frame by frame in turn, so that the machine's drift falls on both alike.
    let mut times = vec![Vec::new(); cases.len()];
    for _ in 0..args.frames.max(1) {
        for (i, frame) in frames.iter().enumerate() {
            let started = Instant::now();
            renderer.render_user_frame(&mut targets[i], frame, &mut out)?;
            times[i].push(started.elapsed().as_secs_f64() * 1e3);
        }
    }
    let medians: Vec<f64> = times
        .into_iter()
        .map(|t| crate::bench::median(t).unwrap_or(f64::NAN))
        .collect();
    let rows = cases
        .iter()
        .zip(&medians)
        .map(|((case, _), &frame_ms)| PeopleRow {
            case: (*case).into(),
            frame_ms,
            against_alone: frame_ms / medians[0],
        })
        .collect();
    Ok(rows)
}

impl FisheyeBenchReport {
    /// The report as a Markdown table.
    pub fn table(&self) -> String {
        let mut out = format!(
            "{}x{} frames of {:?} with no camera frame, on {}; error against the f64 ray cast through the same lens\n\n\
             | camera | faces (px) | frame ms | x pinhole | first frame +ms | within 2 levels | p99 levels | max | PSNR dB |\n\
             |---|---:|---:|---:|---:|---:|---:|---:|---:|\n",
            self.width, self.height, self.scene, self.adapter
        );
        for r in &self.rows {
            out.push_str(&format!(
                "| {} | {} ({}) | {:.1} | {:.2} | {:.0} | {:.4} | {} | {} | {:.1} |\n",
                r.lens,
                r.faces,
                r.face_px,
                r.frame_ms,
                r.against_pinhole,
                r.first_frame_ms,
                r.error.within_2,
                r.error.p99,
                r.error.max,
                r.error.psnr_db
            ));
        }
        if !self.people.is_empty() {
            out.push_str(
                "\nA keyed frame of a room that is all real, every pixel composited\n\n\
                 | frame | frame ms | x no one |\n|---|---:|---:|\n",
            );
            for r in &self.people {
                out.push_str(&format!(
                    "| {} | {:.1} | {:.2} |\n",
                    r.case, r.frame_ms, r.against_alone
                ));
            }
        }
        out
    }
}

/// Runs `mrdome bench fisheye` and prints its report.
///
/// # Errors
/// As [`measure`].
pub fn run(args: &FisheyeBenchArgs) -> anyhow::Result<()> {
    let report = measure(args)?;
    crate::bench::print_report(&report, args.json, || report.table())
}
