//! `mrdome render`: one frame of a scene to a PNG through the server's renderer, no network
//! (`--dome`: one domemaster, `crate::dome_cmd`).
//!
//! Useful to check a scene file, a pose a client sent, or a golden image by eye. The frame goes
//! through exactly the per-frame path a dome user's frames take (same pipelines, same
//! composite), just with a PNG in and out instead of JPEG over a WebSocket.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use mrdome_protocol::{Intrinsics, Pose};
use serde::Deserialize;

use mrdome_model::codec;
use mrdome_model::scene::Scene;
use mrdome_render::{Gpu, Renderer};

const POSE_HELP: &str = "\
Camera pose as JSON, the mrdome_protocol::Pose fields plus an optional frame size:

  {\"position\": [0.0, 1.3, 2.6],
   \"orientation\": [-0.1743, 0.0, 0.0, 0.9847],
   \"intrinsics\": {\"fx\": 623.5, \"fy\": 623.5, \"cx\": 640.0, \"cy\": 360.0},
   \"width\": 1280, \"height\": 720}

position: camera centre in world metres (+y up). orientation: unit quaternion [x, y, z, w]
taking camera vectors to world vectors; the camera looks along its -z with +x right and +y up.
intrinsics: pinhole focal lengths and principal point in pixels, row 0 at the top.
width/height (optional, both or neither): the frame size the intrinsics are for; if the
rendered frame has another size, the intrinsics are scaled to it. Without them the
intrinsics are taken to be for the rendered frame. Without --pose, the scene's viewpoint.";

#[derive(Debug, clap::Args)]
pub struct RenderArgs {
    /// Scene file.
    #[arg(long, value_name = "FILE", default_value = "scenes/demo-dome.json")]
    pub scene: PathBuf,
    /// Camera pose file (JSON); see --help for the format [default: the scene's viewpoint].
    #[arg(long, value_name = "POSE.json", long_help = POSE_HELP)]
    pub pose: Option<PathBuf>,
    /// Camera frame to composite over (PNG); its size sets the frame size. Without it, the
    /// scene's backdrop colour at the --width/--height, pose or viewpoint size.
    #[arg(long, value_name = "FRAME.png")]
    pub camera: Option<PathBuf>,
    /// Where to write the rendered frame (PNG).
    #[arg(long, value_name = "OUT.png")]
    pub out: PathBuf,
    /// Frame width in pixels [default: the camera frame's, else the pose file's, else the
    /// scene viewpoint's].
    #[arg(long)]
    pub width: Option<u32>,
    /// Frame height in pixels [default: as for --width].
    #[arg(long)]
    pub height: Option<u32>,
    #[command(flatten)]
    pub dome: crate::dome_cmd::DomeArgs,
}

/// The `--pose` file.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
struct PoseFile {
    position: [f32; 3],
    orientation: [f32; 4],
    intrinsics: Intrinsics,
    #[serde(default)]
    width: Option<u32>,
    #[serde(default)]
    height: Option<u32>,
}

impl PoseFile {
    fn load(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading pose file {}", path.display()))?;
        let file: PoseFile =
            serde_json::from_str(&text).with_context(|| format!("pose file {}", path.display()))?;
        if file.width.is_some() != file.height.is_some() {
            bail!(
                "pose file {}: give both width and height, or neither",
                path.display()
            );
        }
        Ok(file)
    }

    fn size(&self) -> Option<(u32, u32)> {
        self.width.zip(self.height)
    }

    /// The pose for a `width` x `height` frame, intrinsics scaled from the file's frame size.
    fn pose_for(&self, width: u32, height: u32) -> Pose {
        let k = self.intrinsics;
        let (sx, sy) = match self.size() {
            Some((w, h)) => (width as f32 / w as f32, height as f32 / h as f32),
            None => (1.0, 1.0),
        };
        let intrinsics = Intrinsics {
            fx: k.fx * sx,
            fy: k.fy * sy,
            cx: k.cx * sx,
            cy: k.cy * sy,
        };
        Pose {
            position: self.position,
            orientation: self.orientation,
            intrinsics,
            lens: mrdome_protocol::Lens::Pinhole,
        }
    }
}

/// The frame size: the camera frame's (the overrides may only agree with it), else the
/// overrides, else the pose file's, else the scene viewpoint's.
fn frame_size(
    args: &RenderArgs,
    camera: Option<(u32, u32)>,
    pose: Option<(u32, u32)>,
    viewpoint: (u32, u32),
) -> anyhow::Result<(u32, u32)> {
    if let Some((w, h)) = camera {
        if args.width.is_some_and(|x| x != w) || args.height.is_some_and(|y| y != h) {
            bail!(
                "--width/--height ask for {}x{}, but the camera frame is {w}x{h}",
                args.width.unwrap_or(w),
                args.height.unwrap_or(h)
            );
        }
        return Ok((w, h));
    }
    let (w, h) = pose.unwrap_or(viewpoint);
    Ok((args.width.unwrap_or(w), args.height.unwrap_or(h)))
}

/// Renders one frame as `args` say and writes it to `args.out`.
///
/// # Errors
/// Unreadable or invalid scene, pose or camera files; no GPU; a frame size the GPU refuses.
pub fn run(args: &RenderArgs) -> anyhow::Result<()> {
    let scene = Scene::load(&args.scene)?;
    if args.dome.dome {
        if args.pose.is_some()
            || args.camera.is_some()
            || args.width.is_some()
            || args.height.is_some()
        {
            bail!(
                "--dome draws the dome eye's view: give --dome-size, --dome-eye and the like, not --pose, --camera, --width or --height"
            );
        }
        return crate::dome_cmd::render_png(&scene, &args.dome, &args.out);
    }
    let pose_file = args.pose.as_deref().map(PoseFile::load).transpose()?;
    let camera = args
        .camera
        .as_deref()
        .map(codec::load_image_rgba)
        .transpose()?;
    let (width, height) = frame_size(
        args,
        camera.as_ref().map(|(_, w, h)| (*w, *h)),
        pose_file.as_ref().and_then(PoseFile::size),
        scene.viewpoint_size(),
    )?;
    let pose = match &pose_file {
        Some(file) => file.pose_for(width, height),
        None => scene.default_pose(width, height),
    };
    let pose = pose.validated().context("invalid pose")?;

    let gpu = Gpu::new_headless()?;
    let mut renderer = Renderer::new(&gpu, &scene)?;
    let mut targets = renderer.targets(width, height)?;
    let mut rgba = Vec::new();
    let timings = renderer.render(
        &mut targets,
        camera.as_ref().map(|(pixels, _, _)| pixels.as_slice()),
        &pose,
        &mut rgba,
    )?;
    codec::encode_png(&args.out, &rgba, width, height)?;
    println!(
        "{}: {width}x{height} of scene {:?} on {} (render {:.1} ms)",
        args.out.display(),
        scene.name,
        gpu.adapter_info().name,
        timings.total().as_secs_f64() * 1e3
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(width: Option<u32>, height: Option<u32>) -> RenderArgs {
        RenderArgs {
            scene: "scene.json".into(),
            pose: None,
            camera: None,
            out: "out.png".into(),
            width,
            height,
            dome: Default::default(),
        }
    }

    #[test]
    fn frame_size_prefers_camera_then_overrides_then_pose_then_viewpoint() {
        let vp = (1280, 720);
        assert_eq!(
            frame_size(&args(None, None), None, None, vp).expect("size"),
            vp
        );
        assert_eq!(
            frame_size(&args(None, None), None, Some((640, 480)), vp).expect("size"),
            (640, 480)
        );
        assert_eq!(
            frame_size(&args(Some(320), None), None, Some((640, 480)), vp).expect("size"),
            (320, 480)
        );
        assert_eq!(
            frame_size(&args(None, None), Some((641, 359)), Some((640, 480)), vp).expect("size"),
            (641, 359)
        );
        assert_eq!(
            frame_size(&args(Some(641), None), Some((641, 359)), None, vp).expect("size"),
            (641, 359)
        );
        assert!(frame_size(&args(Some(640), None), Some((641, 359)), None, vp).is_err());
    }

    #[test]
    fn pose_file_parses_and_scales_intrinsics_to_the_frame() {
        let json = r#"{"position": [0, 1.3, 2.6], "orientation": [0, 0, 0, 1],
                       "intrinsics": {"fx": 600, "fy": 610, "cx": 320, "cy": 240}, "width": 640, "height": 480}"#;
        let file: PoseFile = serde_json::from_str(json).expect("pose file");
        let pose = file.pose_for(1280, 960);
        assert_eq!(
            pose.intrinsics,
            Intrinsics {
                fx: 1200.0,
                fy: 1220.0,
                cx: 640.0,
                cy: 480.0
            }
        );
        assert_eq!(file.pose_for(640, 480).intrinsics, file.intrinsics);
        let unknown = r#"{"position": [0, 0, 0], "orientation": [0, 0, 0, 1],
                          "intrinsics": {"fx": 1, "fy": 1, "cx": 0, "cy": 0}, "fov": 60}"#;
        assert!(serde_json::from_str::<PoseFile>(unknown).is_err());
    }

    #[test]
    fn renders_a_camera_frame_to_png() {
        mrdome_render::skip_without_gpu!();
        let dir = std::env::temp_dir().join(format!("mrdome-render-cmd-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let camera = dir.join("camera.png");
        let frame: Vec<u8> = (0..80 * 45)
            .flat_map(|i| [(i % 80 * 3) as u8, (i / 80 * 5) as u8, 90, 255])
            .collect();
        codec::encode_png(&camera, &frame, 80, 45).expect("camera png");
        let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenes/demo-dome.json");
        let out = dir.join("out.png");
        let args = RenderArgs {
            scene,
            pose: None,
            camera: Some(camera),
            out: out.clone(),
            width: None,
            height: None,
            dome: Default::default(),
        };
        run(&args).expect("render");
        let (rgba, w, h) = codec::load_image_rgba(&out).expect("output png");
        assert_eq!((w, h), (80, 45));
        let changed = rgba
            .chunks_exact(4)
            .zip(frame.chunks_exact(4))
            .filter(|(a, b)| a != b)
            .count();
        assert!(
            changed > 50 && changed < 80 * 45 / 2,
            "{changed} pixels show the bunny"
        );
        std::fs::remove_dir_all(&dir).expect("clean up");
    }
}
