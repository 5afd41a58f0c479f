//! GPU tests on the real device (lavapipe on CPU-only hosts). Few and small: lavapipe shares
//! the machine's cores with every other test.

use mrdome_model::rng::SplitMix64;
use std::path::{Path, PathBuf};

use mrdome_protocol::{Intrinsics, Pose};

use super::frame::{Frame, RenderSource};
use super::projection::PixelRect;
use super::{FrameTargets, RenderError, Renderer, TransferRequest};
use mrdome_model::color::composite_pixel;
use mrdome_model::scene::Scene;

pub(super) fn scenes_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenes")
}

pub(super) fn demo_scene() -> Scene {
    Scene::load(&scenes_dir().join("demo-dome.json")).expect("the demo scene loads")
}

fn f16_to_f64(bits: u16) -> f64 {
    let sign = if bits & 0x8000 != 0 { -1.0 } else { 1.0 };
    let exponent = i32::from((bits >> 10) & 0x1f);
    let fraction = f64::from(bits & 0x3ff);
    match exponent {
        0 => sign * fraction * 2f64.powi(-24),
        31 if fraction == 0.0 => sign * f64::INFINITY,
        31 => f64::NAN,
        _ => sign * (1.0 + fraction / 1024.0) * 2f64.powi(exponent - 15),
    }
}

/// Reads the mesh pass's Rgba16Float colour target back, through a buffer whose rows are
/// padded to wgpu's 256-byte copy alignment.
pub(super) fn read_render(renderer: &Renderer, targets: &FrameTargets) -> Vec<[f64; 4]> {
    let (device, queue) = (renderer.device(), renderer.queue());
    let colour = &targets
        .scene
        .as_ref()
        .expect("the scene has a mesh pass")
        .colour;
    let (w, h) = targets.size();
    let row_bytes = (w * 8).next_multiple_of(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT);
    let buffer = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("test render readback"),
        size: u64::from(row_bytes * h),
        usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    let mut encoder = device.create_command_encoder(&Default::default());
    encoder.copy_texture_to_buffer(
        colour.texture.as_image_copy(),
        wgpu::TexelCopyBufferInfo {
            buffer: &buffer,
            layout: wgpu::TexelCopyBufferLayout {
                offset: 0,
                bytes_per_row: Some(row_bytes),
                rows_per_image: Some(h),
            },
        },
        wgpu::Extent3d {
            width: w,
            height: h,
            depth_or_array_layers: 1,
        },
    );
    queue.submit([encoder.finish()]);
    buffer.slice(..).map_async(wgpu::MapMode::Read, |result| {
        result.expect("map the render readback")
    });
    device
        .poll(wgpu::PollType::wait_indefinitely())
        .expect("GPU finishes");
    let view = buffer.slice(..).get_mapped_range().expect("mapped");
    let mut pixels = Vec::with_capacity((w * h) as usize);
    for row in view.chunks_exact(row_bytes as usize) {
        for px in row[..(w * 8) as usize].chunks_exact(8) {
            pixels.push(std::array::from_fn(|c| {
                f16_to_f64(u16::from_le_bytes([px[2 * c], px[2 * c + 1]]))
            }));
        }
    }
    pixels
}

/// Checks every output byte against the f64 reference: within one level, and identical where
/// nothing covers the video.
fn assert_matches_reference(video: &[u8], render: &[[f64; 4]], out: &[u8]) {
    assert_eq!(out.len(), video.len());
    for (i, ((v, r), o)) in video
        .chunks_exact(4)
        .zip(render)
        .zip(out.chunks_exact(4))
        .enumerate()
    {
        let v: [u8; 4] = v.try_into().expect("4 bytes");
        let expected = composite_pixel(v, *r);
        if r[3].is_nan() || r[3] <= 0.0 {
            assert_eq!(o, v, "pixel {i}: uncovered video must come back unchanged");
        }
        for c in 0..4 {
            assert!(
                o[c].abs_diff(expected[c]) <= 1,
                "pixel {i} channel {c}: GPU {o:?}, reference {expected:?} (video {v:?}, render {r:?})"
            );
        }
    }
}

#[test]
fn composite_matches_f64_reference_on_random_frames() {
    crate::skip_without_gpu!();
    let gpu = crate::test_gpu::gpu();
    let mut renderer = Renderer::new(gpu, &demo_scene()).expect("renderer");
    let mut rng = SplitMix64::new(0x5eed_0001);
    for (w, h) in [(641, 359), (1, 1)] {
        let mut targets = renderer.targets(w, h).expect("targets");
        let pixels = (w * h) as usize;
        // Random linear colours up to 4.0 (past the clamp), coverage a third 0, a third 1 and
        // a third anywhere in between.
        let mut halves = Vec::with_capacity(pixels * 4);
        for _ in 0..pixels {
            for _ in 0..3 {
                halves.push((rng.next_u64() % 0x4401) as u16);
            }
            halves.push(match rng.next_u64() % 3 {
                0 => 0,
                1 => 0x3c00,
                _ => (rng.next_u64() % 0x3c01) as u16,
            });
        }
        let colour = &targets.scene.as_ref().expect("mesh pass").colour.texture;
        crate::wgpu_util::write_f16_bits(renderer.queue(), colour, &halves, w, h);
        let render: Vec<[f64; 4]> = halves
            .chunks_exact(4)
            .map(|px| std::array::from_fn(|c| f16_to_f64(px[c])))
            .collect();
        let video = rng.bytes(pixels * 4);
        let pose = demo_scene().default_pose(w, h);
        let mut out = Vec::new();
        let frame = Frame {
            camera_rgba: Some(&video),
            pose: &pose,
            keyer: None,
            people: Default::default(),
            transfer: &TransferRequest::OFF,
        };
        renderer
            .render_from(
                RenderSource::Preloaded(Some(PixelRect::full(w, h))),
                &mut targets,
                &frame,
                &mut out,
            )
            .expect("composite");
        assert_matches_reference(&video, &render, &out);
    }
}

#[test]
fn empty_scene_returns_video_unchanged_and_backdrop_without_video() {
    crate::skip_without_gpu!();
    let gpu = crate::test_gpu::gpu();
    let scene = Scene::from_json_str(
        r##"{"name": "empty", "backdrop_srgb": "#3a3f4a"}"##,
        &scenes_dir(),
    )
    .expect("empty scene");
    let mut renderer = Renderer::new(gpu, &scene).expect("renderer");
    assert!(!renderer.has_mesh_pass());
    let mut rng = SplitMix64::new(0x5eed_0002);
    let mut out = Vec::new();
    for (w, h) in [(641, 359), (1, 1)] {
        let mut targets = renderer.targets(w, h).expect("targets");
        let video = rng.bytes((w * h * 4) as usize);
        let pose = scene.default_pose(w, h);
        renderer
            .render(&mut targets, Some(&video), &pose, &mut out)
            .expect("render");
        assert!(
            out == video,
            "{w}x{h}: the video must come back byte for byte"
        );
        renderer
            .render(&mut targets, None, &pose, &mut out)
            .expect("render");
        assert_eq!(out.len(), video.len());
        assert!(
            out.chunks_exact(4).all(|px| px == [0x3a, 0x3f, 0x4a, 255]),
            "{w}x{h}: backdrop"
        );
    }
}

#[test]
fn demo_bunny_lands_where_the_pose_projects_it() {
    crate::skip_without_gpu!();
    let gpu = crate::test_gpu::gpu();
    let scene = demo_scene();
    let mut renderer = Renderer::new(gpu, &scene).expect("renderer");
    let (w, h) = (640, 480);
    let mut targets = renderer.targets(w, h).expect("targets");
    // An orbit position a synthetic client uses, with an off-centre principal point.
    let intrinsics = Intrinsics {
        cx: 331.5,
        cy: 229.0,
        ..Intrinsics::from_vertical_fov(w, h, 60.0)
    };
    let pose = Pose::look_at([1.6, 1.45, 2.0], [0.0, 0.35, 0.0], intrinsics).expect("pose");
    let video: Vec<u8> = [0, 0, 0, 255].repeat((w * h) as usize);
    let mut out = Vec::new();
    // Geometry and the plain composite; colour transfer has its own tests (`color_tests`).
    renderer
        .render_frame(
            &mut targets,
            Some(&video),
            &pose,
            None,
            &TransferRequest::OFF,
            &mut out,
        )
        .expect("render");
    let render = read_render(&renderer, &targets);
    assert!(
        render.iter().flatten().all(|c| c.is_finite()),
        "non-finite render values"
    );
    assert_matches_reference(&video, &render, &out);

    // The trusted slow path: which pixel centres the projected triangles cover, in f64.
    let reference = reference_coverage(&scene, &pose, w, h);
    let gpu_covered: Vec<bool> = render.iter().map(|px| px[3] > 0.0).collect();
    let centroid = |mask: &[bool]| {
        let (mut sx, mut sy, mut n) = (0.0, 0.0, 0.0);
        for (i, _) in mask.iter().enumerate().filter(|(_, c)| **c) {
            sx += f64::from(i as u32 % w) + 0.5;
            sy += f64::from(i as u32 / w) + 0.5;
            n += 1.0;
        }
        ([sx / n, sy / n], n)
    };
    let (gpu_centroid, count) = centroid(&gpu_covered);
    let (cpu_centroid, cpu_count) = centroid(&reference);
    assert!(count > 2000.0, "the bunny covers only {count} pixels");
    // Rasterisers differ only on pixel centres within rounding of a triangle edge.
    let mismatched = gpu_covered
        .iter()
        .zip(&reference)
        .filter(|(a, b)| a != b)
        .count();
    assert!(
        (mismatched as f64) < 0.002 * cpu_count,
        "{mismatched} of {cpu_count} pixels disagree with the reference"
    );
    let shift = (gpu_centroid[0] - cpu_centroid[0]).hypot(gpu_centroid[1] - cpu_centroid[1]);
    assert!(
        shift < 0.1,
        "coverage centroid {gpu_centroid:?} vs reference {cpu_centroid:?}"
    );

    // And the mesh's world centre projects into the middle of what was drawn. The box centre
    // is not the silhouette's centroid (the bunny's mass sits low and behind its ears), so this
    // is the coarse check; the reference coverage above is the sharp one.
    let centre = pose
        .project(scene.world_bounds_centre(0).expect("bunny"))
        .expect("in view");
    let off = (gpu_centroid[0] - centre[0]).hypot(gpu_centroid[1] - centre[1]);
    assert!(
        off < 20.0,
        "coverage centroid {gpu_centroid:?} is {off:.1} px from the projected centre {centre:?}"
    );
}

/// Pixels whose centre (i + 0.5, j + 0.5) lies inside a projected triangle of any mesh, in f64.
fn reference_coverage(scene: &Scene, pose: &Pose, w: u32, h: u32) -> Vec<bool> {
    let mut covered = vec![false; (w * h) as usize];
    for mesh in &scene.meshes {
        let projected: Vec<[f64; 2]> = mesh
            .vertices
            .iter()
            .map(|v| {
                pose.project(mesh.to_world(v.position))
                    .expect("every vertex in front of the camera")
            })
            .collect();
        for tri in mesh.indices.chunks_exact(3) {
            let [a, b, c] = [0, 1, 2].map(|k| projected[tri[k] as usize]);
            let edge = |p: [f64; 2], q: [f64; 2], x: f64, y: f64| {
                (q[0] - p[0]) * (y - p[1]) - (q[1] - p[1]) * (x - p[0])
            };
            if edge(a, b, c[0], c[1]) == 0.0 {
                continue;
            }
            let lo = |k: usize| a[k].min(b[k]).min(c[k]).floor().max(0.0) as u32;
            let hi = |k: usize, n: u32| (a[k].max(b[k]).max(c[k]).ceil().max(0.0) as u32).min(n);
            for y in lo(1)..hi(1, h) {
                for x in lo(0)..hi(0, w) {
                    let (px, py) = (f64::from(x) + 0.5, f64::from(y) + 0.5);
                    let e = [edge(a, b, px, py), edge(b, c, px, py), edge(c, a, px, py)];
                    if e.iter().all(|v| *v >= 0.0) || e.iter().all(|v| *v <= 0.0) {
                        covered[(y * w + x) as usize] = true;
                    }
                }
            }
        }
    }
    covered
}

#[test]
fn hard_cases_give_finite_pixels_or_clear_errors() {
    crate::skip_without_gpu!();
    let gpu = crate::test_gpu::gpu();
    let demo = demo_scene();
    let (w, h) = (96, 72);
    let finite = |renderer: &Renderer, targets: &FrameTargets| {
        let render = read_render(renderer, targets);
        assert!(
            render.iter().flatten().all(|c| c.is_finite()),
            "non-finite render values"
        );
        render.iter().filter(|px| px[3] > 0.0).count()
    };

    // A point light sitting exactly on a vertex of the bunny, and the camera inside the bunny.
    let vertex = demo.meshes[0].to_world(demo.meshes[0].vertices[0].position);
    let json = format!(
        r#"{{"name": "hard", "ambient": [0, 0, 0],
            "light": {{"kind": "point", "position": [{}, {}, {}], "color": [1, 1, 1], "intensity": 5}},
            "meshes": [{{"id": "bunny", "obj": "bunny_small.obj", "albedo": [0.8, 0.8, 0.8],
                         "translation": {:?}, "rotation": {:?}, "scale": {:?}}}]}}"#,
        vertex[0],
        vertex[1],
        vertex[2],
        demo.meshes[0].transform.translation,
        demo.meshes[0].transform.rotation,
        demo.meshes[0].transform.scale,
    );
    let scene = Scene::from_json_str(&json, &scenes_dir()).expect("hard scene");
    let mut renderer = Renderer::new(gpu, &scene).expect("renderer");
    let mut targets = renderer.targets(w, h).expect("targets");
    let mut out = Vec::new();
    renderer
        .render(&mut targets, None, &scene.default_pose(w, h), &mut out)
        .expect("light on a vertex");
    finite(&renderer, &targets);
    let centre = scene
        .world_bounds_centre(0)
        .expect("bunny")
        .map(|c| c as f32);
    let inside = Pose::look_at(
        centre,
        [centre[0] + 1.0, centre[1], centre[2] - 0.5],
        Intrinsics::from_vertical_fov(w, h, 90.0),
    )
    .expect("pose");
    renderer
        .render(&mut targets, None, &inside, &mut out)
        .expect("camera inside the mesh");
    assert!(
        finite(&renderer, &targets) > 0,
        "from inside, the bunny's inner surface is visible"
    );

    // Bad inputs are errors, and the next good frame renders.
    let good = demo.default_pose(w, h);
    let short = vec![0u8; (w * h * 4 - 4) as usize];
    assert!(matches!(
        renderer.render(&mut targets, Some(&short), &good, &mut out),
        Err(RenderError::CameraFrameSize { .. })
    ));
    let nan = Pose {
        position: [f32::NAN, 0.0, 0.0],
        ..good
    };
    assert!(matches!(
        renderer.render(&mut targets, None, &nan, &mut out),
        Err(RenderError::Pose(_))
    ));
    let zero = Pose {
        orientation: [0.0; 4],
        ..good
    };
    assert!(matches!(
        renderer.render(&mut targets, None, &zero, &mut out),
        Err(RenderError::Pose(_))
    ));
    let fisheye = Pose {
        lens: mrdome_protocol::Lens::Equidistant { fov_degrees: 180.0 },
        ..good
    };
    // A fisheye lens is drawn through cube faces of its own (`fisheye_tests`); one the lens
    // model refuses is a bad pose.
    renderer
        .render(&mut targets, None, &fisheye, &mut out)
        .expect("a fisheye frame");
    let inverted = Pose {
        lens: mrdome_protocol::Lens::KannalaBrandt {
            fov_degrees: 180.0,
            k: [-0.5, 0.0, 0.0, 0.0],
        },
        ..good
    };
    assert!(matches!(
        renderer.render(&mut targets, None, &inverted, &mut out),
        Err(RenderError::Pose(_))
    ));
    renderer
        .render(&mut targets, None, &good, &mut out)
        .expect("a good frame after bad ones");
    assert_eq!(out.len(), (w * h * 4) as usize);
    assert!(renderer.targets(0, 5).is_err());
}

/// A 2 m square facing `normal` through the origin, with that normal on every vertex.
pub(super) fn quad_obj(normal: [f64; 3]) -> String {
    let n = glam::DVec3::from(normal).normalize();
    let a = n.any_orthonormal_vector();
    let b = n.cross(a);
    let corner = |u: f64, v: f64| a * u + b * v;
    let [p0, p1, p2, p3] = [
        corner(-1.0, -1.0),
        corner(1.0, -1.0),
        corner(1.0, 1.0),
        corner(-1.0, 1.0),
    ];
    format!(
        "v {} {} {}\nv {} {} {}\nv {} {} {}\nv {} {} {}\nvn {} {} {}\nf 1//1 2//1 3//1\nf 1//1 3//1 4//1\n",
        p0.x, p0.y, p0.z, p1.x, p1.y, p1.z, p2.x, p2.y, p2.z, p3.x, p3.y, p3.z, n.x, n.y, n.z
    )
}

#[test]
fn environment_light_matches_equation_13_and_band_convolution() {
    crate::skip_without_gpu!();
    use mrdome_model::sh::GRACE_CATHEDRAL as GRACE;
    use mrdome_model::sh::{ShCoefficients, irradiance, irradiance_eq13};
    let gpu = crate::test_gpu::gpu();
    let dir = std::env::temp_dir().join(format!("mrdome-env-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    // Order 3 adds odd-band coefficients, whose irradiance is zero (A_3 = 0): the GPU must
    // agree with band convolution there too.
    let mut order3: Vec<[f64; 3]> = GRACE.to_vec();
    order3.extend((0..7).map(|i| [0.05 * f64::from(i) - 0.1, 0.02, -0.03]));
    let cases: [(usize, Vec<[f64; 3]>, [f64; 3]); 4] = [
        (2, GRACE.to_vec(), [0.0, 1.0, 0.0]),
        (2, GRACE.to_vec(), [0.0, -1.0, 0.0]),
        (2, GRACE.to_vec(), [0.6, 0.48, 0.64]),
        (3, order3, [-0.36, 0.8, -0.48]),
    ];
    for (k, (order, coefficients, normal)) in cases.iter().enumerate() {
        let obj = dir.join(format!("quad{k}.obj"));
        std::fs::write(&obj, quad_obj(*normal)).expect("write quad");
        let n = glam::DVec3::from(*normal).normalize();
        let eye = n * 3.0;
        let json = serde_json::json!({
            "name": "environment",
            "meshes": [{"id": "quad", "obj": obj.file_name().and_then(|f| f.to_str()),
                        "albedo": [1.0, 1.0, 1.0]}],
            "environment": {"coefficients": coefficients, "order": order, "transfer_samples": 0},
        });
        let scene = Scene::from_json_str(&json.to_string(), &dir).expect("scene");
        let mut renderer = Renderer::new(gpu, &scene).expect("renderer");
        let (w, h) = (32, 32);
        let mut targets = renderer.targets(w, h).expect("targets");
        // Looking straight down the normal; `look_at` needs the view off the vertical, so aim
        // a hair beside the centre.
        let eye_f = [eye.x as f32, eye.y as f32, eye.z as f32];
        let lens = Intrinsics::from_vertical_fov(w, h, 40.0);
        let pose = Pose::look_at(eye_f, [0.001, 0.0, 0.0], lens)
            .or_else(|| Pose::look_at(eye_f, [0.0, 0.001, 0.0], lens))
            .expect("pose");
        let mut out = Vec::new();
        renderer
            .render(&mut targets, None, &pose, &mut out)
            .expect("render");
        let render = renderer.read_render(&targets).expect("render readback");
        let centre = render[(h / 2 * w + w / 2) as usize];
        let coeffs = ShCoefficients::new(*order, coefficients.clone()).expect("coefficients");
        let want = if *order == 2 {
            irradiance_eq13(&GRACE, *normal)
        } else {
            irradiance(&coeffs, *normal)
        };
        for c in 0..3 {
            let expected = want[c].max(0.0) / std::f64::consts::PI;
            let got = f64::from(centre[c]);
            assert!(
                (got - expected).abs() <= 2e-3 * expected.abs() + 1e-4,
                "case {k}, channel {c}: GPU {got}, reference {expected}"
            );
        }
        assert_eq!(centre[3], 1.0, "case {k}: the quad covers the centre");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn precomputed_transfer_lights_each_vertex_by_a_dot_product() {
    crate::skip_without_gpu!();
    use mrdome_model::sh::GRACE_CATHEDRAL as GRACE;
    use mrdome_model::sh::{ShCoefficients, irradiance_eq13};
    let gpu = crate::test_gpu::gpu();
    let dir = std::env::temp_dir().join(format!("mrdome-prt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    std::fs::write(dir.join("quad.obj"), quad_obj([0.0, 1.0, 0.0])).expect("write quad");
    let json = serde_json::json!({
        "name": "transfer",
        "meshes": [{"id": "quad", "obj": "quad.obj", "albedo": [1.0, 1.0, 1.0]}],
        "environment": {"coefficients": GRACE, "order": 2, "transfer_samples": 1024},
    });
    let scene = Scene::from_json_str(&json.to_string(), &dir).expect("scene");
    let env = scene.environment.as_ref().expect("environment");
    let transfer = &env.transfer.as_ref().expect("precomputed transfer")[0];
    assert_eq!(transfer.len(), 4, "one transfer vector per vertex");
    let lighting = ShCoefficients::new(2, GRACE.to_vec()).expect("coefficients");
    // The CPU's per-vertex radiance; the GPU interpolates between the vertices' values.
    let cpu: Vec<[f64; 3]> = (0..4)
        .map(|i| transfer.radiance(i, &lighting, [1.0; 3]))
        .collect();
    let mut renderer = Renderer::new(gpu, &scene).expect("renderer");
    let (w, h) = (32, 32);
    let mut targets = renderer.targets(w, h).expect("targets");
    let pose = Pose::look_at(
        [0.0, 3.0, 0.0],
        [0.001, 0.0, 0.0],
        Intrinsics::from_vertical_fov(w, h, 40.0),
    )
    .expect("pose");
    let mut out = Vec::new();
    renderer
        .render(&mut targets, None, &pose, &mut out)
        .expect("render");
    let render = renderer.read_render(&targets).expect("render readback");
    let centre = render[(h / 2 * w + w / 2) as usize];
    let exact = irradiance_eq13(&GRACE, [0.0, 1.0, 0.0]);
    for c in 0..3 {
        let got = f64::from(centre[c]);
        let lo = cpu.iter().map(|v| v[c]).fold(f64::INFINITY, f64::min);
        let hi = cpu.iter().map(|v| v[c]).fold(f64::NEG_INFINITY, f64::max);
        assert!(
            got >= lo - 1e-3 * lo.abs() - 1e-4 && got <= hi + 1e-3 * hi.abs() + 1e-4,
            "channel {c}: GPU {got} outside the vertices' CPU values [{lo}, {hi}]"
        );
        // Nothing shadows a lone quad: its transfer is the clamped cosine's, to the sampling
        // error of 1024 rays.
        let expected = exact[c] / std::f64::consts::PI;
        assert!(
            (got - expected).abs() <= 0.03 * expected.abs() + 1e-3,
            "channel {c}: GPU {got}, unshadowed {expected}"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_bunny_shadows_the_real_table_by_the_transfer_ratio() {
    crate::skip_without_gpu!();
    use mrdome_model::color::{decode_srgb8, encode_srgb8};
    let gpu = crate::test_gpu::gpu();
    let scene = Scene::load(&scenes_dir().join("bunny-table.json")).expect("bunny-table scene");
    let env = scene.environment.as_ref().expect("environment");
    let shadow = &env.phantom_shadows[0];
    let mut renderer = Renderer::new(gpu, &scene).expect("renderer");
    let (w, h) = (320, 180);
    let mut targets = renderer.targets(w, h).expect("targets");
    let pose = scene.default_pose(w, h);
    let grey = 144u8;
    let video: Vec<u8> = [grey, grey, grey, 255].repeat((w * h) as usize);
    let mut out = Vec::new();
    renderer
        .render(&mut targets, Some(&video), &pose, &mut out)
        .expect("render");
    let render = renderer.read_render(&targets).expect("render readback");
    // The f64 shadow of every table vertex the bunny does not hide, by luminance.
    let lum = |c: [f64; 3]| 0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2];
    let count = mrdome_model::sh::basis::coefficient_count(env.order);
    let visible: Vec<(f64, [f64; 3], [u32; 2])> = scene.phantoms[0]
        .mesh()
        .positions
        .iter()
        .enumerate()
        .filter_map(|(i, p)| {
            let px = pose.project(p.map(f64::from))?;
            let (x, y) = (px[0].floor(), px[1].floor());
            if !(x >= 1.0 && y >= 1.0 && x < f64::from(w - 1) && y < f64::from(h - 1)) {
                return None;
            }
            let at = [x as u32, y as u32];
            // Clear of the bunny and its edge.
            let covered = (0..3).any(|dy| {
                (0..3).any(|dx| render[((at[1] + dy - 1) * w + at[0] + dx - 1) as usize][3] > 0.0)
            });
            if covered {
                return None;
            }
            let ratio: [f64; 3] = std::array::from_fn(|c| {
                let dot = |t: &[f32]| -> f64 {
                    (0..count)
                        .map(|k| f64::from(t[i * count + k]) * env.radiance[k][c])
                        .sum()
                };
                (dot(&shadow.occluded.coefficients) / dot(&shadow.free.coefficients))
                    .clamp(0.0, 1.0)
            });
            Some((lum(ratio), ratio, at))
        })
        .collect();
    let (darkest, ratio, at) = visible
        .iter()
        .copied()
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .expect("visible table vertices");
    assert!(darkest < 0.8, "the bunny casts a shadow ({darkest})");
    let pixel = |at: [u32; 2]| {
        let i = ((at[1] * w + at[0]) * 4) as usize;
        [out[i], out[i + 1], out[i + 2]]
    };
    let got = pixel(at);
    for c in 0..3 {
        let expected = encode_srgb8(decode_srgb8(grey) * ratio[c]);
        assert!(
            got[c].abs_diff(expected) <= 6,
            "channel {c} at {at:?}: GPU {}, f64 shadow {expected}",
            got[c]
        );
    }
    assert!(got[1] + 15 < grey, "the shadow darkens the table: {got:?}");
    // Far from the bunny the table keeps nearly all its light.
    let (brightest, _, far) = visible
        .iter()
        .copied()
        .max_by(|a, b| a.0.total_cmp(&b.0))
        .expect("visible table vertices");
    assert!(brightest > 0.9, "{brightest}");
    assert!(pixel(far)[1] + 14 >= grey, "{:?}", pixel(far));
}

#[test]
fn a_frame_without_a_key_colour_after_a_keyed_one_shows_only_itself() {
    crate::skip_without_gpu!();
    // In a scene that keys, a frame without a key colour (the CLI's, a benchmark's) is copied
    // where the composite and the statistics read keyed frames. Nothing of the keyed frame
    // before it may remain, whether the keyed rows are padded (641 wide) or not (64).
    let gpu = crate::test_gpu::gpu();
    let scene = demo_scene();
    let mut renderer = Renderer::new(gpu, &scene).expect("renderer");
    let keyer = mrdome_model::chroma_key::Keyer::new(
        mrdome_protocol::KeyColor::new(0, 255, 0),
        mrdome_model::chroma_key::KeyParams::default(),
    )
    .expect("keyer");
    let transfer = TransferRequest::from_settings(&Default::default());
    let mut rng = SplitMix64::new(0x5eed_0003);
    for (w, h) in [(641, 359), (64, 48)] {
        let pose = scene.default_pose(w, h);
        let keyed_video = rng.bytes((w * h * 4) as usize);
        let video = rng.bytes((w * h * 4) as usize);
        let mut fresh = renderer.targets(w, h).expect("targets");
        let mut expected = Vec::new();
        let alone = renderer
            .render_frame(
                &mut fresh,
                Some(&video),
                &pose,
                None,
                &transfer,
                &mut expected,
            )
            .expect("frame");
        let mut used = renderer.targets(w, h).expect("targets");
        let mut out = Vec::new();
        renderer
            .render_frame(
                &mut used,
                Some(&keyed_video),
                &pose,
                Some(&keyer),
                &transfer,
                &mut out,
            )
            .expect("keyed frame");
        let after = renderer
            .render_frame(&mut used, Some(&video), &pose, None, &transfer, &mut out)
            .expect("frame after a keyed one");
        assert!(
            out == expected,
            "{w}x{h}: the frame differs after a keyed one"
        );
        let (a, b) = (
            alone.transfer.expect("stats"),
            after.transfer.expect("stats"),
        );
        assert_eq!(a.video, b.video, "{w}x{h}: video statistics");
        // Most of the frame is the video itself, byte for byte.
        let same = out
            .chunks_exact(4)
            .zip(video.chunks_exact(4))
            .filter(|(o, v)| o[..3] == v[..3])
            .count();
        assert!(
            same > (w * h) as usize * 3 / 4,
            "{w}x{h}: {same} pixels are the video"
        );
    }
}

#[test]
fn target_bytes_are_known_before_allocation_for_every_scene_and_size() {
    crate::skip_without_gpu!();
    let gpu = crate::test_gpu::gpu();
    let mut paths: Vec<PathBuf> = std::fs::read_dir(scenes_dir())
        .expect("the scenes folder reads")
        .map(|entry| entry.expect("a scenes folder entry").path())
        .filter(|path| path.extension().is_some_and(|e| e == "json"))
        .collect();
    paths.sort();
    assert!(!paths.is_empty(), "no scenes in {}", scenes_dir().display());
    let mut scenes: Vec<(String, Scene)> = paths
        .iter()
        .map(|path| {
            let scene = Scene::load(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            (path.display().to_string(), scene)
        })
        .collect();
    // And a scene without meshes: no mesh pass, no key, no imposters, no phantoms.
    let empty = r##"{"name": "empty", "backdrop_srgb": "#3a3f4a"}"##;
    let empty = Scene::from_json_str(empty, &scenes_dir()).expect("empty scene");
    scenes.push(("empty".into(), empty));
    for (name, scene) in &scenes {
        let renderer = Renderer::new(gpu, scene).expect("renderer");
        let mut smaller = 0;
        for (w, h) in [(1, 1), (7, 5), (641, 479), (1280, 720), (1921, 1081)] {
            let predicted = renderer.target_bytes(w, h);
            let mut targets = renderer.targets(w, h).expect("targets");
            assert_eq!(predicted, targets.gpu_bytes(), "{name} at {w}x{h}");
            assert!(
                predicted > smaller,
                "{name} at {w}x{h}: {predicted} bytes, not more than {smaller} for a smaller frame"
            );
            smaller = predicted;
            // Benchmarks' timestamps are not a user's frame memory.
            renderer.time_statistics(&mut targets);
            assert_eq!(predicted, targets.gpu_bytes(), "{name} at {w}x{h}, timed");
        }
        assert_eq!(renderer.target_bytes(0, 480), 0, "{name}: a refused size");
    }
}
