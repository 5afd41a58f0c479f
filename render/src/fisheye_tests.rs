//! Fisheye frames on the GPU: the warp against its f64 twin, boxes seen through equidistant and
//! Kannala–Brandt lenses where the f64 ray cast puts them (rendered, and keyed and composited
//! behind a frame of cloth), and a keyed fisheye frame composited as a pinhole frame is.

use mrdome_model::chroma_key::{KeyParams, Keyer};
use mrdome_model::color::encode_srgb8;
use mrdome_model::raytrace::Reference;
use mrdome_model::scene::Scene;
use mrdome_protocol::{Intrinsics, KeyColor, Lens, Pose};

use super::fisheye::sample_render;
use super::frame::{Frame, People};
use super::tests::{demo_scene, read_render, scenes_dir};
use super::{RenderError, Renderer, TransferRequest};

const W: u32 = 96;
const H: u32 = 80;

/// Two boxes: one ahead (across the seam of the two faces in front of a 180-degree lens), one
/// far off the axis, up and to the left, where the lens bends most; `keyed`, with the chroma
/// key on (the camera frame's cloth shows the scene).
fn boxes(keyed: bool) -> Scene {
    let json = serde_json::json!({
        "name": "fisheye boxes",
        "backdrop_srgb": "#000000",
        "ambient": [0.15, 0.15, 0.15],
        "lights": [{"kind": "directional", "id": "sun", "direction": [0.3, -1.0, -0.5],
                    "color": [1.0, 1.0, 1.0], "intensity": 2.0, "shadows": false}],
        "meshes": [
            {"id": "ahead", "obj": "cube.obj", "albedo": [0.7, 0.5, 0.3],
             "translation": [0.1, 1.4, -1.3], "scale": 0.5},
            {"id": "aside", "obj": "cube.obj", "albedo": [0.3, 0.6, 0.7],
             "translation": [-1.2, 2.2, -0.5], "scale": 0.6}
        ],
        "keying": {"enabled": keyed},
        "color_transfer": {"enabled": false}
    });
    Scene::from_json_str(&json.to_string(), &scenes_dir()).expect("scene")
}

fn fisheye(fov: f32, k: Option<[f32; 4]>) -> Pose {
    super::fisheye::tests::fisheye(W, H, fov, k)
}

#[test]
fn boxes_seen_through_fisheye_lenses_land_where_the_f64_model_puts_them() {
    crate::skip_without_gpu!();
    let gpu = crate::test_gpu::gpu();
    let scene = boxes(false);
    let reference = Reference::new(&scene).expect("reference");
    let mut renderer = Renderer::new(gpu, &scene).expect("renderer");
    let mut targets = renderer.targets(W, H).expect("targets");
    // The same boxes behind a camera frame that is all cloth, keyed and composited: the scene
    // shows wherever the cloth is, so the composite is the render.
    let keyed_scene = boxes(true);
    let mut keyed = Renderer::new(gpu, &keyed_scene).expect("renderer");
    let mut keyed_targets = keyed.targets(W, H).expect("targets");
    let key = KeyColor::new(0, 255, 0);
    let keyer = Keyer::new(key, KeyParams::default()).expect("keyer");
    let cloth: Vec<u8> = (0..W * H).flat_map(|_| [0, 255, 0, 255]).collect();
    let transfer = TransferRequest::from_settings(&keyed_scene.color_transfer);
    for (fov, k) in [
        (180.0, None),
        (150.0, Some([0.03, -0.01, 0.0, 0.0])),
        (220.0, Some([-0.02, 0.002, 0.0, 0.0])),
    ] {
        let pose = fisheye(fov, k);
        let want: Vec<_> = (0..W * H)
            .map(|i| {
                let (x, y) = (f64::from(i % W) + 0.5, f64::from(i / W) + 0.5);
                reference.pixel(&pose, x, y)
            })
            .collect();
        let mut out = Vec::new();
        renderer
            .render(&mut targets, None, &pose, &mut out)
            .expect("a fisheye frame");
        boxes_where_the_model_puts_them(&out, &want, &format!("{fov} degrees, rendered"));
        let frame = Frame {
            camera_rgba: Some(&cloth),
            pose: &pose,
            keyer: Some(&keyer),
            people: People::default(),
            transfer: &transfer,
        };
        let mut composite = Vec::new();
        keyed
            .render_user_frame(&mut keyed_targets, &frame, &mut composite)
            .expect("a keyed fisheye frame");
        boxes_where_the_model_puts_them(
            &composite,
            &want,
            &format!("{fov} degrees, keyed and composited"),
        );
    }
}

/// That `out` (RGBA8, W x H) shows the boxes where the f64 model puts them (`want`, a sample a
/// pixel): any pixel that differs within 1 px of the model's outline, the flat inside of each
/// box face within 2 levels of the model's colour.
fn boxes_where_the_model_puts_them(
    out: &[u8],
    want: &[Option<mrdome_model::raytrace::Sample>],
    what: &str,
) {
    // Seen: covered by a box at least about a fifth (the dimmest face is 60 levels over the
    // black backdrop), so that the faint fringe of a bilinear tap is not counted.
    let seen = |i: usize| out[4 * i..4 * i + 3].iter().any(|&c| c > 12);
    let at = |x: i64, y: i64| (y * i64::from(W) + x) as usize;
    let (mut boundary, mut hits, mut compared) = (0, 0, 0);
    let mut worst = 0.0f64;
    for y in 0..i64::from(H) {
        for x in 0..i64::from(W) {
            let i = at(x, y);
            let neighbours: Vec<usize> = (-1..=1)
                .flat_map(|dy| (-1..=1).map(move |dx| (x + dx, y + dy)))
                .filter(|&(nx, ny)| {
                    (0..i64::from(W)).contains(&nx) && (0..i64::from(H)).contains(&ny)
                })
                .map(|(nx, ny)| at(nx, ny))
                .collect();
            hits += usize::from(want[i].is_some());
            if seen(i) != want[i].is_some() {
                // Only on the outline: some neighbour within 1 px is on the other side.
                assert!(
                    neighbours
                        .iter()
                        .any(|&n| want[n].is_some() != want[i].is_some()),
                    "{what}: pixel ({x}, {y}) is more than 1 px from where the f64 model puts \
                     the boxes' outline"
                );
                boundary += 1;
                continue;
            }
            // Inside one flat face of a box, the colour is the reference's.
            let Some(sample) = &want[i] else { continue };
            let flat = neighbours.iter().all(|&n| {
                want[n].as_ref().is_some_and(|s| {
                    s.mesh == sample.mesh
                        && (0..3).all(|c| (s.radiance[c] - sample.radiance[c]).abs() < 1e-9)
                })
            });
            if flat {
                for c in 0..3 {
                    let level = f64::from(encode_srgb8(sample.radiance[c].clamp(0.0, 1.0)));
                    worst = worst.max((f64::from(out[4 * i + c]) - level).abs());
                }
                compared += 1;
            }
        }
    }
    assert!(hits > 150, "{what}: the boxes cover {hits} pixels");
    assert!(compared > 30, "{what}: {compared} flat pixels");
    assert!(worst <= 2.0, "{what}: {worst} levels off the reference");
    assert!(
        boundary < hits / 2,
        "{what}: {boundary} outline pixels differ"
    );
}

#[test]
fn the_warp_matches_its_f64_twin_and_draws_only_the_faces_it_needs() {
    crate::skip_without_gpu!();
    let gpu = crate::test_gpu::gpu();
    let scene = boxes(false);
    let mut renderer = Renderer::new(gpu, &scene).expect("renderer");
    let mut targets = renderer.targets(W, H).expect("targets");
    let pose = fisheye(180.0, Some([0.01, 0.0, 0.0, 0.0]));
    let mut out = Vec::new();
    renderer
        .render(&mut targets, None, &pose, &mut out)
        .expect("a fisheye frame");
    let fisheye = targets.fisheye.as_ref().expect("the faces are kept");
    let layout = &fisheye.warp.layout;
    assert_eq!(layout.face_count(), 4, "a 180-degree lens takes four faces");
    let side = layout.target_side();
    let faces: Vec<Vec<[f32; 4]>> = fisheye
        .faces
        .iter()
        .map(|face| {
            read_render(&renderer, face)
                .into_iter()
                .map(|px| px.map(|c| c as f32))
                .collect()
        })
        .collect();
    let warped = read_render(&renderer, &targets);
    let mut covered = 0;
    for y in 0..H {
        for x in 0..W {
            let got = warped[(y * W + x) as usize];
            let want = match layout.tap(x, y) {
                Some((slot, uv)) => sample_render(&faces[slot], side, uv),
                None => [0.0; 4],
            };
            covered += usize::from(want[3] > 0.0);
            for c in 0..4 {
                // The render is stored as f16: 2^-11 relative, and coverage's division at
                // a faint edge.
                let tolerance =
                    2e-3 * want[c].abs().max(1.0) + if want[3] < 0.05 { 0.02 } else { 0.0 };
                assert!(
                    (got[c] - want[c]).abs() <= tolerance,
                    "({x}, {y}) channel {c}: warp {} against f64 {}",
                    got[c],
                    want[c]
                );
            }
        }
    }
    assert!(covered > 150, "{covered} pixels see a box");
    // The same targets go on with a pinhole frame, and a fisheye one again.
    let pinhole = scene.default_pose(W, H);
    renderer
        .render(&mut targets, None, &pinhole, &mut out)
        .expect("a pinhole frame on the same targets");
    let mut again = Vec::new();
    let mut first = Vec::new();
    renderer
        .render(&mut targets, None, &pose, &mut again)
        .expect("fisheye again");
    let mut fresh = renderer.targets(W, H).expect("targets");
    renderer
        .render(&mut fresh, None, &pose, &mut first)
        .expect("fisheye fresh");
    assert!(again == first, "a reused fisheye frame is the fresh one");
    // A view of several cameras takes pinhole poses only.
    let off = TransferRequest::OFF;
    let frame = Frame {
        camera_rgba: None,
        pose: &pose,
        keyer: None,
        people: People::default(),
        transfer: &off,
    };
    let mut outs = vec![Vec::new()];
    let mut view = vec![renderer.targets(W, H).expect("targets")];
    assert!(matches!(
        renderer.render_view(&mut view, &[frame], &mut outs),
        Err(RenderError::Lens { .. })
    ));
}

#[test]
fn a_keyed_fisheye_frame_keeps_the_real_and_shows_the_scene_on_the_cloth() {
    crate::skip_without_gpu!();
    let gpu = crate::test_gpu::gpu();
    let scene = demo_scene();
    assert!(scene.keying.enabled);
    let mut renderer = Renderer::new(gpu, &scene).expect("renderer");
    let mut targets = renderer.targets(W, H).expect("targets");
    // Close to the bunny, through a 120-degree lens: the bunny ahead, across the middle.
    let f = H as f32 / 2.0 / 60f32.to_radians();
    let intrinsics = Intrinsics {
        fx: f,
        fy: f,
        cx: W as f32 / 2.0,
        cy: H as f32 / 2.0,
    };
    let pose = Pose {
        lens: Lens::Equidistant { fov_degrees: 120.0 },
        ..Pose::look_at([0.0, 0.6, 1.2], [0.0, 0.3, 0.0], intrinsics).expect("pose")
    };
    // The left half is the cloth (the key colour), the right half a real grey wall.
    let key = KeyColor::new(0, 255, 0);
    let mut video = vec![0u8; (W * H * 4) as usize];
    for (i, px) in video.chunks_exact_mut(4).enumerate() {
        let real = (i as u32 % W) >= W / 2;
        px.copy_from_slice(&if real {
            [128, 120, 110, 255]
        } else {
            [0, 255, 0, 255]
        });
    }
    let keyer = Keyer::new(key, KeyParams::default()).expect("keyer");
    let transfer = TransferRequest::from_settings(&Default::default());
    let frame = Frame {
        camera_rgba: Some(&video),
        pose: &pose,
        keyer: Some(&keyer),
        people: People::default(),
        transfer: &transfer,
    };
    let mut out = Vec::new();
    let report = renderer
        .render_user_frame(&mut targets, &frame, &mut out)
        .expect("a keyed fisheye frame");
    let backdrop = scene.backdrop_srgb;
    let (mut real, mut cloth, mut drawn) = (0, 0, 0);
    for y in 0..H {
        for x in 0..W {
            let i = 4 * (y * W + x) as usize;
            let px = &out[i..i + 3];
            // Away from the key's soft edge at the middle.
            if x >= W / 2 + 2 {
                assert_eq!(px, &video[i..i + 3], "({x}, {y}): the real wall is kept");
                real += 1;
            } else if x + 2 < W / 2 {
                assert!(px != [0, 255, 0], "({x}, {y}): no key colour left");
                if px == backdrop {
                    cloth += 1;
                } else {
                    drawn += 1;
                }
            }
        }
    }
    assert!(real > 0 && cloth > 0, "{real} real, {cloth} backdrop");
    assert!(drawn > 30, "the scene shows on the cloth: {drawn} pixels");
    // The render is matched to the video, as in a pinhole frame.
    assert!(report.transfer.is_some(), "the colour transfer ran");
}

/// The bunny on the real table through a 160-degree lens shades the table as a pinhole of the
/// same pose does: every uncovered table pixel of the fisheye frame, where the pinhole's
/// (four times as fine) is smooth, within 3 levels of the pinhole's pixel along the same ray.
#[test]
fn a_phantoms_shadow_through_a_lens_is_the_pinholes() {
    crate::skip_without_gpu!();
    let gpu = crate::test_gpu::gpu();
    let scene = Scene::load(&scenes_dir().join("bunny-table.json")).expect("scene");
    assert!(!scene.phantoms.is_empty());
    let mut renderer = Renderer::new(gpu, &scene).expect("renderer");
    let keyer = Keyer::new(KeyColor::new(0, 255, 0), KeyParams::default()).expect("keyer");
    // Everything real: a grey room, the table top included. Returns the frame and which
    // pixels the bunny covers.
    let mut frame_of = |pose: &Pose, (w, h): (u32, u32)| {
        let video = [150u8, 150, 150, 255].repeat((w * h) as usize);
        let mut targets = renderer.targets(w, h).expect("targets");
        let frame = Frame {
            camera_rgba: Some(&video),
            pose,
            keyer: Some(&keyer),
            people: People::default(),
            transfer: &TransferRequest::OFF,
        };
        let mut out = Vec::new();
        renderer
            .render_user_frame(&mut targets, &frame, &mut out)
            .expect("frame");
        let covered: Vec<bool> = read_render(&renderer, &targets)
            .iter()
            .map(|r| r[3] > 0.0)
            .collect();
        (out, covered)
    };
    // Close over the table, the bunny and its shadow below the middle.
    let view = Pose::look_at(
        [0.0, 1.45, 0.9],
        [0.05, 0.75, -0.1],
        Intrinsics::from_vertical_fov(W, H, 60.0),
    )
    .expect("pose");
    let lens = super::fisheye::tests::with_lens(view, W, H, 160.0, None);
    let fine = 192;
    let pinhole = Pose {
        intrinsics: Intrinsics::from_vertical_fov(fine, fine, 90.0),
        ..view
    };
    let (through_lens, lens_covered) = frame_of(&lens, (W, H));
    let (through_pinhole, pinhole_covered) = frame_of(&pinhole, (fine, fine));
    let level = |out: &[u8], i: usize| i32::from(out[4 * i]);
    let (mut compared, mut shadowed, mut worst) = (0, 0, 0);
    for y in 0..H {
        for x in 0..W {
            let i = (y * W + x) as usize;
            let Some(ray) = lens.pixel_ray([f64::from(x) + 0.5, f64::from(y) + 0.5]) else {
                continue;
            };
            let eye = lens.position.map(f64::from);
            let Some([u, v]) = pinhole.project([eye[0] + ray[0], eye[1] + ray[1], eye[2] + ray[2]])
            else {
                continue;
            };
            let (px, py) = (u.floor() as i64, v.floor() as i64);
            if lens_covered[i]
                || !(2..i64::from(fine) - 2).contains(&px)
                || !(2..i64::from(fine) - 2).contains(&py)
            {
                continue;
            }
            let around: Vec<usize> = (-2..=2)
                .flat_map(|dy| {
                    (-2..=2).map(move |dx| ((py + dy) * i64::from(fine) + px + dx) as usize)
                })
                .collect();
            let levels: Vec<i32> = around.iter().map(|&j| level(&through_pinhole, j)).collect();
            let smooth = levels
                .iter()
                .max()
                .zip(levels.iter().min())
                .is_some_and(|(a, b)| a - b <= 4);
            if !smooth || around.iter().any(|&j| pinhole_covered[j]) {
                continue;
            }
            let want = level(&through_pinhole, (py * i64::from(fine) + px) as usize);
            let got = level(&through_lens, i);
            worst = worst.max((got - want).abs());
            compared += 1;
            shadowed += usize::from(want < 145);
        }
    }
    assert!(compared > 100, "{compared} table pixels compared");
    assert!(shadowed > 10, "{shadowed} of them in the bunny's shadow");
    assert!(worst <= 3, "{worst} levels from the pinhole's shading");
}

/// A person's card stands between two boxes before a fisheye camera whose frame is all real:
/// the near box covers the person where it is in front of their silhouette, the far box is
/// hidden behind them, and the rest is the video (real things in front of the virtual ones),
/// each where the f64 model puts it but for pixels on an outline.
#[test]
fn a_person_seen_through_a_fisheye_lens_is_behind_the_near_box_and_before_the_far_one() {
    use mrdome_model::imposter::{Card, TEXTURE_HEIGHT, TEXTURE_WIDTH, body_silhouette};
    crate::skip_without_gpu!();
    const SIZE: (u32, u32) = (240, 200);
    let json = serde_json::json!({
        "name": "a person between boxes",
        "backdrop_srgb": "#000000",
        "ambient": [0.4, 0.4, 0.4],
        "lights": [{"kind": "directional", "id": "sun", "direction": [0.3, -1.0, -0.5],
                    "color": [1.0, 1.0, 1.0], "intensity": 1.5, "shadows": false}],
        "meshes": [
            {"id": "near", "obj": "cube.obj", "albedo": [0.9, 0.9, 0.2],
             "translation": [0.2, 1.3, -1.8], "scale": 0.35},
            {"id": "far", "obj": "cube.obj", "albedo": [0.9, 0.9, 0.2],
             "translation": [-0.2, 0.9, -4.5], "scale": 0.8}
        ],
        "color_transfer": {"enabled": false}
    });
    let scene = Scene::from_json_str(&json.to_string(), &scenes_dir()).expect("scene");
    let reference = Reference::new(&scene).expect("reference");
    let mut renderer = Renderer::new(crate::test_gpu::gpu(), &scene).expect("renderer");
    let (w, h) = SIZE;
    let mut targets = renderer.targets(w, h).expect("targets");
    let ahead = Pose::look_at(
        [0.0, 1.5, 0.0],
        [0.0, 1.3, -1.0],
        Intrinsics::from_vertical_fov(8, 8, 60.0),
    )
    .expect("pose");
    let video: Vec<u8> = (0..w * h).flat_map(|_| [200, 60, 180, 255]).collect();
    let keyer = Keyer::new(KeyColor::new(0, 255, 0), KeyParams::default()).expect("keyer");
    let card = Card::facing([0.0, 1.6, -3.0], 0.0, [0.0, 1.5, 0.0]);
    let person = [super::Imposter {
        card,
        layer: super::imposter_pass::BODY_LAYER,
    }];
    let body = body_silhouette();
    for (name, k) in [
        ("equidistant", None),
        ("Kannala-Brandt", Some([0.03, -0.01, 0.0, 0.0])),
    ] {
        let pose = super::fisheye::tests::with_lens(ahead, w, h, 120.0, k);
        let frame = Frame {
            camera_rgba: Some(&video),
            pose: &pose,
            keyer: Some(&keyer),
            people: People {
                imposters: &person,
                ..People::default()
            },
            transfer: &TransferRequest::OFF,
        };
        let mut out = Vec::new();
        renderer
            .render_user_frame(&mut targets, &frame, &mut out)
            .expect("a keyed fisheye frame");
        // Where the f64 model puts the near box in front of the person's silhouette.
        let origin = pose.position.map(f64::from);
        let on_person = |dir: [f64; 3]| {
            let [tl, tr, _, bl] = card.corners();
            let (across, down) = (
                [0, 1, 2].map(|i| tr[i] - tl[i]),
                [0, 1, 2].map(|i| bl[i] - tl[i]),
            );
            let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
            let normal = card.normal();
            let t = dot(normal, [0, 1, 2].map(|i| tl[i] - origin[i])) / dot(normal, dir);
            let offset = [0, 1, 2].map(|i| origin[i] + t * dir[i] - tl[i]);
            let (u, v) = (
                dot(offset, across) / dot(across, across),
                dot(offset, down) / dot(down, down),
            );
            let texel = |s: f64, n: u32| ((s * f64::from(n)) as u32).min(n - 1);
            t > 0.0
                && (0.0..=1.0).contains(&u)
                && (0.0..=1.0).contains(&v)
                && body
                    [(texel(v, TEXTURE_HEIGHT) * TEXTURE_WIDTH + texel(u, TEXTURE_WIDTH)) as usize]
                    >= 0.5
        };
        let want: Vec<bool> = (0..w * h)
            .map(|i| {
                let pixel = [f64::from(i % w) + 0.5, f64::from(i / w) + 0.5];
                pose.pixel_ray(pixel).is_some_and(|dir| {
                    reference.ray(origin, dir).is_some_and(|s| s.mesh == 0) && on_person(dir)
                })
            })
            .collect();
        let shown = |i: usize| (0..4).any(|c| out[4 * i + c].abs_diff(video[4 * i + c]) > 12);
        let (mut agree, mut outline) = (0, 0);
        for y in 0..h as i64 {
            for x in 0..w as i64 {
                let i = (y * i64::from(w) + x) as usize;
                if shown(i) == want[i] {
                    agree += usize::from(want[i]);
                    continue;
                }
                let near_outline = (-1..=1).any(|dy| {
                    (-1..=1).any(|dx| {
                        let (nx, ny) = (x + dx, y + dy);
                        (0..i64::from(w)).contains(&nx)
                            && (0..i64::from(h)).contains(&ny)
                            && want[(ny * i64::from(w) + nx) as usize] != want[i]
                    })
                });
                assert!(
                    near_outline,
                    "{name}: pixel ({x}, {y}) shows {} where the model has {}",
                    if shown(i) { "the box" } else { "the video" },
                    if want[i] { "the box" } else { "the video" }
                );
                outline += 1;
            }
        }
        let inside = want.iter().filter(|v| **v).count();
        eprintln!(
            "{name}: the near box over the person on {agree} of {inside} pixels, {outline} differ on outlines"
        );
        assert!(
            inside > 100 && agree as f64 >= 0.8 * inside as f64,
            "{name}: {agree} of {inside}"
        );
    }
}
