//! The 360-degree surround on the GPU against its f64 twin (`Surround::radiance`): on the cloth
//! of a keyed pinhole frame, everywhere without a camera frame, through a fisheye lens, and
//! never on the real things in front.

use mrdome_model::chroma_key::{KeyParams, Keyer};
use mrdome_model::color::encode_srgb8;
use mrdome_model::scene::Scene;
use mrdome_model::surround::Surround;
use mrdome_protocol::{Intrinsics, KeyColor, Pose};

use super::frame::{Frame, People};
use super::tests::{read_render, scenes_dir};
use super::{Renderer, TransferRequest, as_stored};

const W: u32 = 96;
const H: u32 = 72;
const KEY: [u8; 3] = [0, 255, 0];

/// A box ahead in a surround smooth on the sphere (around the seam in u and at the poles),
/// turned 30 degrees.
fn scene(dir: &std::path::Path, placed: bool) -> Scene {
    let (w, h) = (128u32, 64u32);
    let image = image::RgbImage::from_fn(w, h, |x, y| {
        let (u, v) = (
            (f64::from(x) + 0.5) / f64::from(w),
            (f64::from(y) + 0.5) / f64::from(h),
        );
        // Fading out toward the poles, where u turns about a point: smooth on the sphere.
        let wave =
            (0.5 + 0.5 * (std::f64::consts::TAU * u).sin()) * (std::f64::consts::PI * v).sin();
        image::Rgb([
            (40.0 + 150.0 * v) as u8,
            (60.0 + 120.0 * wave) as u8,
            (200.0 - 100.0 * v) as u8,
        ])
    });
    image.save(dir.join("sky.png")).expect("write the surround");
    let mut surround = serde_json::json!({"image": "sky.png", "heading_degrees": 30.0});
    if placed {
        surround["radius_m"] = serde_json::json!(6.0);
        surround["centre"] = serde_json::json!([1.0, 1.0, -1.0]);
    }
    let json = serde_json::json!({
        "name": "surround",
        "ambient": [0.3, 0.3, 0.3],
        "meshes": [{"id": "box", "obj": scenes_dir().join("cube.obj"), "albedo": [0.8, 0.2, 0.2],
                    "translation": [0.0, 1.5, -2.0], "scale": 0.4}],
        "surround": surround,
        "color_transfer": {"enabled": false}
    });
    Scene::from_json_str(&json.to_string(), dir).expect("scene")
}

/// Renders `pose` over a frame of bare cloth (`video: true`) or none, keyed; returns the frame
/// and which pixels the box covers.
fn render(
    renderer: &mut Renderer,
    pose: &Pose,
    video: bool,
    real: &[bool],
) -> (Vec<u8>, Vec<bool>) {
    let mut camera = Vec::with_capacity((W * H * 4) as usize);
    for &is_real in real {
        camera.extend_from_slice(&if is_real {
            [150, 120, 100, 255]
        } else {
            [KEY[0], KEY[1], KEY[2], 255]
        });
    }
    let keyer =
        Keyer::new(KeyColor::new(KEY[0], KEY[1], KEY[2]), KeyParams::default()).expect("keyer");
    let mut targets = renderer.targets(W, H).expect("targets");
    let frame = Frame {
        camera_rgba: video.then_some(camera.as_slice()),
        pose,
        keyer: Some(&keyer),
        people: People::default(),
        transfer: &TransferRequest::OFF,
    };
    let mut out = Vec::new();
    renderer
        .render_user_frame(&mut targets, &frame, &mut out)
        .expect("frame");
    let covered = read_render(renderer, &targets)
        .iter()
        .map(|px| px[3] > 0.0)
        .collect();
    (out, covered)
}

/// The levels by which the uncovered cloth pixels of `out` differ from the surround along each
/// pixel's ray: (pixels compared, within 1 level, the largest difference).
fn against_reference(
    surround: &Surround,
    pose: &Pose,
    out: &[u8],
    covered: &[bool],
    real: &[bool],
) -> (usize, usize, u8) {
    let (mut compared, mut within, mut worst) = (0, 0, 0u8);
    for y in 0..H {
        for x in 0..W {
            let i = (y * W + x) as usize;
            // Away from the box's outline and the real patch's edge.
            let near = |test: &dyn Fn(usize) -> bool| {
                (-1i64..=1).any(|dy| {
                    (-1i64..=1).any(|dx| {
                        let (nx, ny) = (i64::from(x) + dx, i64::from(y) + dy);
                        (0..i64::from(W)).contains(&nx)
                            && (0..i64::from(H)).contains(&ny)
                            && test((ny * i64::from(W) + nx) as usize)
                    })
                })
            };
            if near(&|j| covered[j] || real[j]) {
                continue;
            }
            let Some(ray) = pose.pixel_ray([f64::from(x) + 0.5, f64::from(y) + 0.5]) else {
                continue;
            };
            let seen = surround.seen_along(pose.position.map(f64::from), ray);
            let want = surround.radiance_with(seen, |t| f64::from(as_stored(t)));
            let diff = (0..3)
                .map(|c| out[4 * i + c].abs_diff(encode_srgb8(want[c].clamp(0.0, 1.0))))
                .max()
                .unwrap_or(0);
            compared += 1;
            within += usize::from(diff <= 1);
            worst = worst.max(diff);
        }
    }
    (compared, within, worst)
}

#[test]
fn the_surround_shows_on_the_cloth_and_without_a_camera_as_its_f64_twin_does() {
    crate::skip_without_gpu!();
    let gpu = crate::test_gpu::gpu();
    let dir = std::env::temp_dir().join(format!("mrdome-surround-gpu-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    for placed in [false, true] {
        surround_case(gpu, &scene(&dir, placed), placed);
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// One scene's frames: pinhole poses with and without a camera frame, and a fisheye.
fn surround_case(gpu: &super::Gpu, scene: &Scene, placed: bool) {
    let mut renderer = Renderer::new(gpu, scene).expect("renderer");
    let twin = scene.surround.as_ref().expect("a surround");
    // Looking ahead and up, across the map's seam behind (+z) too with the second pose.
    let k = Intrinsics::from_vertical_fov(W, H, 70.0);
    let ahead = Pose::look_at([0.0, 1.5, 0.0], [0.1, 1.8, -1.0], k).expect("pose");
    let behind = Pose::look_at([0.3, 1.2, 0.5], [-0.2, 0.6, 1.5], k).expect("pose");
    // A real thing in the middle of the cloth, left as it is.
    let real: Vec<bool> = (0..W * H)
        .map(|i| (30..50).contains(&(i % W)) && (40..60).contains(&(i / W)))
        .collect();
    for (name, pose) in [("ahead", ahead), ("behind", behind)] {
        for video in [true, false] {
            let patch = if video {
                real.clone()
            } else {
                vec![false; real.len()]
            };
            let (out, covered) = render(&mut renderer, &pose, video, &patch);
            let (compared, within, worst) = against_reference(twin, &pose, &out, &covered, &patch);
            eprintln!(
                "{name} (on a sphere: {placed}), video {video}: {within} of {compared} within 1 level, worst {worst}"
            );
            assert!(
                compared > (W * H) as usize / 2,
                "{name}: {compared} compared"
            );
            assert!(
                within as f64 >= 0.995 * compared as f64 && worst <= 3,
                "{name}, video {video}: {within} of {compared} within 1 level, worst {worst}"
            );
            if video {
                let i = ((50 * W + 40) * 4) as usize;
                assert_eq!(
                    &out[i..i + 3],
                    &[150, 120, 100],
                    "{name}: the real thing is kept"
                );
            }
        }
    }
    // Unkeyed, nothing is cloth: the video stands behind the render, and no surround shows.
    let video = [KEY[0], KEY[1], KEY[2], 255].repeat((W * H) as usize);
    let mut targets = renderer.targets(W, H).expect("targets");
    let mut out = Vec::new();
    renderer
        .render(&mut targets, Some(&video), &ahead, &mut out)
        .expect("an unkeyed frame");
    assert_eq!(&out[..4], &video[..4], "the video, not the surround");
    // A fisheye camera sees it through its lens (resampled from its faces).
    let lens = super::fisheye::tests::with_lens(ahead, W, H, 180.0, None);
    let no_patch = vec![false; real.len()];
    let (out, covered) = render(&mut renderer, &lens, true, &no_patch);
    let (compared, within, worst) = against_reference(twin, &lens, &out, &covered, &no_patch);
    eprintln!(
        "fisheye (on a sphere: {placed}): {within} of {compared} within 1 level, worst {worst}"
    );
    assert!(
        compared > (W * H) as usize / 3,
        "fisheye: {compared} compared"
    );
    assert!(
        within as f64 >= 0.98 * compared as f64 && worst <= 4,
        "fisheye: {within} of {compared} within 1 level, worst {worst}"
    );
    // The vehicle travels 2.5 m: the sphere's surround moves past the room as its twin says
    // (and, infinitely far, stays as it was), through a pinhole and a lens.
    let travelled = [1.5, 0.3, -2.0];
    renderer.set_vehicle(travelled);
    let moved = twin.with_vehicle_at(travelled);
    let mut changed = 0;
    for (name, pose, share) in [("pinhole", ahead, 0.995), ("fisheye", lens, 0.98)] {
        let (out, covered) = render(&mut renderer, &pose, false, &no_patch);
        let (compared, within, worst) = against_reference(&moved, &pose, &out, &covered, &no_patch);
        let (_, unmoved, _) = against_reference(twin, &pose, &out, &covered, &no_patch);
        eprintln!(
            "{name}, travelled (on a sphere: {placed}): {within} of {compared} within 1 level of the moved twin, worst {worst}; {unmoved} of the unmoved"
        );
        assert!(
            within as f64 >= share * compared as f64 && worst <= 4,
            "{name}, travelled: {within} of {compared} within 1 level, worst {worst}"
        );
        changed += compared - unmoved;
    }
    assert_eq!(
        changed > 0,
        placed,
        "only a surround on a sphere moves with the vehicle"
    );
    renderer.set_vehicle([0.0; 3]);
}
