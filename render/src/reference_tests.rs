//! The colour transfer's reference region on the GPU against the f64 reference
//! (`mrdome_model::color_transfer::choose_reference`): keyed frames of a real table (a phantom)
//! and the hard cases give the same statistics, the same reference and the same frame; and the
//! real green-screen frame leaves the bunny on its table as it is on bare cloth.

use std::path::{Path, PathBuf};

use mrdome_protocol::{
    ColorTransferSettings, KeyColor, ReferenceFallback, ReferenceKind, ReferenceRegion,
    ReferenceSettings,
};

use super::color_tests::{STATS_TOLERANCE, assert_stats_agree, assert_within_one_level, widen};
use super::key_pass::KeyPass;
use super::{Renderer, TransferReport, TransferRequest};
use mrdome_model::chroma_key::{KeyParams, Keyer};
use mrdome_model::codec::JpegCodec;
use mrdome_model::color::decode_srgb8;
use mrdome_model::color_transfer::synthetic::{KeyedRoom, Person, paint_real};
use mrdome_model::color_transfer::{self, Composited, Frame, RegionInputs, SurfaceTriangle};
use mrdome_model::scene::Scene;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The bunny on the real table, in a warm light and a blue sky's ambient (so that its colour
/// varies, as a real render's does), in a dome that keys.
fn table_scene() -> Scene {
    let json = r#"{
        "name": "bunny on the table",
        "light": {"kind": "directional", "direction": [-0.4, -1.0, -0.3], "color": [1.0, 0.8, 0.55],
                  "intensity": 2.5},
        "ambient": [0.04, 0.07, 0.14],
        "meshes": [{"id": "bunny", "name": "Stanford bunny", "obj": "bunny_small.obj",
                    "albedo": [0.78, 0.74, 0.68], "translation": [0.07965, 0.58506, -0.1409],
                    "rotation": [0.0, 0.34202, 0.0, 0.93969], "scale": 5.0}],
        "phantoms": [{"id": "table", "quad": {"center": [0.0, 0.75, 0.0], "size": [1.6, 1.0]}}]
    }"#;
    Scene::from_json_str(json, &repo().join("scenes")).expect("table scene")
}

/// The scene's phantoms as the reference region looks for them.
fn surface_quads(scene: &Scene) -> Vec<SurfaceTriangle> {
    SurfaceTriangle::of_phantoms(&scene.phantoms)
}

/// `camera` through the key pass alone: the keyed frame the composite reads.
fn key_alone(keyer: &Keyer, camera: &[u8], (w, h): (u32, u32)) -> Vec<u8> {
    let pass = KeyPass::new(crate::test_gpu::gpu()).expect("key pass");
    let mut alone = pass.standalone(w, h, keyer).expect("key targets");
    let mut keyed = Vec::new();
    pass.key_frame(&mut alone, keyer, camera, &mut keyed)
        .expect("key");
    keyed
}

/// A keyed frame through the renderer and the same frame in f64 from the key pass's output:
/// both, and the GPU's report.
fn frame_both(
    renderer: &mut Renderer,
    scene: &Scene,
    room: &KeyedRoom,
    camera: &[u8],
    settings: &ColorTransferSettings,
) -> (Vec<u8>, TransferReport, Composited, Vec<u8>) {
    let (w, h) = (room.width, room.height);
    let keyer = Keyer::new(KeyColor(room.key), KeyParams::default()).expect("keyer");
    let mut targets = renderer.targets(w, h).expect("targets");
    let mut out = Vec::new();
    let report = renderer
        .render_frame(
            &mut targets,
            Some(camera),
            &room.pose,
            Some(&keyer),
            &TransferRequest::from_settings(settings),
            &mut out,
        )
        .expect("frame");
    let keyed = key_alone(&keyer, camera, (w, h));
    let render = widen(&renderer.read_render(&targets).expect("render readback"));
    let nearer = read_nearer(renderer, &targets);
    let quads = surface_quads(scene);
    let frame = Frame {
        width: w,
        height: h,
        video_srgb: &keyed,
        render_linear: &render,
        keyed: Some(scene.backdrop_srgb),
        region: RegionInputs {
            pose: Some(&room.pose),
            surfaces: &quads,
            people: None,
        },
        objects: None,
        nearer: Some(&nearer),
    };
    let reference = color_transfer::composite(&frame, settings, None);
    (
        out,
        report.transfer.expect("statistics ran"),
        reference,
        keyed,
    )
}

/// The GPU's statistics, transfer and reference as the f64 reference has them: the video's,
/// the render's and the transfer's as every colour test checks them, and the surfaces', the
/// phantoms' area, the reference's kind and pixels.
fn assert_agree(name: &str, gpu: &TransferReport, reference: &Composited) {
    eprintln!("case: {name}");
    assert_stats_agree(gpu, reference);
    assert_eq!(
        gpu.surfaces.count, reference.surfaces.count,
        "{name}: surfaces samples"
    );
    let err = color_transfer::relative_error(&gpu.surfaces, &reference.surfaces);
    assert!(
        err <= STATS_TOLERANCE,
        "{name}: surfaces statistics off by {err:e}: {:?} {:?}",
        gpu.surfaces,
        reference.surfaces
    );
    assert_eq!(
        gpu.surface_area, reference.surface_area,
        "{name}: phantom area"
    );
    let used = reference.reference.expect("a reference");
    assert_eq!(
        gpu.reference_kind,
        Some(used.kind),
        "{name}: reference kind"
    );
    assert_eq!(
        gpu.reference_used(1).map(|r| r.pixels),
        Some(used.pixels),
        "{name}"
    );
    let finite = |s: &[f64]| s.iter().all(|x| x.is_finite());
    assert!(
        finite(&gpu.target_mean) && finite(&gpu.scale),
        "{name}: {gpu:?}"
    );
}

/// Opaque camera pixels: the key decides what is real.
fn opaque(rgba: &[u8]) -> Vec<u8> {
    rgba.chunks_exact(4)
        .flat_map(|p| [p[0], p[1], p[2], 255])
        .collect()
}

#[test]
fn the_reference_region_and_its_hard_cases_match_the_f64_reference() {
    crate::skip_without_gpu!();
    let gpu = crate::test_gpu::gpu();
    let scene = table_scene();
    let mut renderer = Renderer::new(gpu, &scene).expect("renderer");
    let room = KeyedRoom::table_scene(320, 180);
    let (keyed_table, _) = room.frame([0.9, 0.85, 0.8], None, 5);
    let table = opaque(&keyed_table);
    let cloth = opaque(&room.cloth());
    let one_pixel = opaque(&room.one_real_pixel(&keyed_table));
    // Black and white keep the matte: both are far from the key colour.
    let black = opaque(&paint_real(&keyed_table, [0, 0, 0]));
    let white = opaque(&paint_real(&keyed_table, [255, 255, 255]));
    let single = ReferenceSettings {
        min_pixels: 1,
        min_real_fraction: 0.0,
        ..Default::default()
    };
    let grey = ReferenceSettings {
        fallback: ReferenceFallback::Color([0.5, 0.5, 0.5]),
        ..Default::default()
    };
    let room_region = ReferenceSettings {
        region: ReferenceRegion::Room,
        ..Default::default()
    };
    let cases: [(&str, &[u8], ReferenceSettings, ReferenceKind); 8] = [
        (
            "the table",
            &table,
            ReferenceSettings::default(),
            ReferenceKind::Surfaces,
        ),
        ("every real pixel", &table, room_region, ReferenceKind::Room),
        (
            "no real pixels",
            &cloth,
            ReferenceSettings::default(),
            ReferenceKind::Fallback,
        ),
        (
            "no real pixels, grey",
            &cloth,
            grey,
            ReferenceKind::Fallback,
        ),
        ("one pixel", &one_pixel, single, ReferenceKind::Surfaces),
        (
            "one pixel, too few",
            &one_pixel,
            ReferenceSettings::default(),
            ReferenceKind::Fallback,
        ),
        (
            "black video",
            &black,
            ReferenceSettings::default(),
            ReferenceKind::Surfaces,
        ),
        (
            "saturated video",
            &white,
            ReferenceSettings::default(),
            ReferenceKind::Surfaces,
        ),
    ];
    for (name, camera, reference, kind) in cases {
        let settings = ColorTransferSettings {
            reference,
            ..Default::default()
        };
        let (out, report, f64_frame, keyed) =
            frame_both(&mut renderer, &scene, &room, camera, &settings);
        assert_eq!(report.reference_kind, Some(kind), "{name}");
        assert_agree(name, &report, &f64_frame);
        assert_within_one_level(&out, &f64_frame.rgba, &keyed);
    }
}

/// A fisheye camera looks for the table through its lens: a keyed frame of the table and a
/// person beside it, through equidistant and Kannala–Brandt lenses, takes the table's pixels
/// as its reference (not the person's), as the f64 reference finds them along the lens's rays.
#[test]
fn a_fisheye_camera_finds_the_table_through_its_lens() {
    crate::skip_without_gpu!();
    let gpu = crate::test_gpu::gpu();
    let scene = table_scene();
    let mut renderer = Renderer::new(gpu, &scene).expect("renderer");
    let (w, h) = (240, 200);
    let pinhole = KeyedRoom::table_scene(w, h);
    let person = Person {
        x: 0.22,
        top: 0.3,
        half_width: 0.08,
    };
    for (name, k) in [
        ("equidistant", None),
        ("Kannala-Brandt", Some([0.04, -0.008, 0.001, -0.0002])),
    ] {
        let room = KeyedRoom {
            pose: crate::fisheye::tests::with_lens(pinhole.pose, w, h, 100.0, k),
            ..pinhole
        };
        let (frame, people) = room.frame([0.9, 0.85, 0.8], Some(person), 11);
        let on_person = people.iter().filter(|p| **p).count();
        let camera = opaque(&frame);
        let settings = ColorTransferSettings::default();
        let (out, report, f64_frame, keyed) =
            frame_both(&mut renderer, &scene, &room, &camera, &settings);
        assert_eq!(
            report.reference_kind,
            Some(ReferenceKind::Surfaces),
            "{name}"
        );
        assert_agree(name, &report, &f64_frame);
        assert_within_one_level(&out, &f64_frame.rgba, &keyed);
        // The table is a part of the real pixels: the person's are left out.
        let real = keyed.chunks_exact(4).filter(|p| p[3] >= 128).count();
        let table = report.surfaces.count as usize;
        assert!(
            table > 1000 && on_person > 1000 && table + on_person <= real + 16,
            "{name}: {table} table samples, {on_person} on the person, {real} real"
        );
    }
}

/// The real green-screen frame (a person in dark trousers and a grey shirt) sent to the
/// default scene: the bunny on the table keeps within 10 % of its luminance over bare cloth.
#[test]
fn the_green_screen_frame_leaves_the_bunny_as_it_is_on_bare_cloth() {
    crate::skip_without_gpu!();
    let gpu = crate::test_gpu::gpu();
    let scene = Scene::load(&repo().join("scenes/bunny-table.json")).expect("default scene");
    let mut renderer = Renderer::new(gpu, &scene).expect("renderer");
    let jpeg = std::fs::read(repo().join("../shared/data/greenscreen/greenscreen.jpg"))
        .expect("the green-screen frame");
    let (w, h) = (640, 360);
    let mut person = Vec::new();
    JpegCodec::new()
        .expect("codec")
        .decode_rgba(&jpeg, w, h, &mut person)
        .expect("decodes");
    let key = KeyColor::new(0x3d, 0xd1, 0x3d);
    let cloth: Vec<u8> = (0..w * h)
        .flat_map(|_| [key.0[0], key.0[1], key.0[2], 255])
        .collect();
    let keyer = Keyer::new(key, KeyParams::default()).expect("keyer");
    let pose = scene.default_pose(w, h);
    let mut run = |camera: &[u8], settings: &ColorTransferSettings| {
        let mut targets = renderer.targets(w, h).expect("targets");
        let mut out = Vec::new();
        let report = renderer
            .render_frame(
                &mut targets,
                Some(camera),
                &pose,
                Some(&keyer),
                &TransferRequest::from_settings(settings),
                &mut out,
            )
            .expect("frame");
        let render = renderer.read_render(&targets).expect("render");
        (out, report.transfer.expect("statistics ran"), render)
    };
    let settings = scene.color_transfer;
    let (bare, bare_report, render) = run(&cloth, &settings);
    let (with_person, report, _) = run(&person, &settings);
    // Where the person stands in front of the bunny the frame shows them, not the bunny.
    let keyed = key_alone(&keyer, &person, (w, h));
    let bunny = |out: &[u8]| {
        let (mut sum, mut n) = (0.0, 0u32);
        for (i, px) in out.chunks_exact(4).enumerate() {
            if render[i][3] >= 0.5 && keyed[i * 4 + 3] == 0 {
                let [r, g, b] = [0, 1, 2].map(|c| decode_srgb8(px[c]));
                sum += 0.2126 * r + 0.7152 * g + 0.0722 * b;
                n += 1;
            }
        }
        assert!(n > 2000, "{n} bunny pixels in view");
        sum / f64::from(n)
    };
    let (on_cloth, in_front) = (bunny(&bare), bunny(&with_person));
    let change = in_front / on_cloth - 1.0;
    eprintln!(
        "bunny luminance {on_cloth:.4} on bare cloth, {in_front:.4} with the person ({:+.2} %); reference {:?} of {} pixels",
        change * 100.0,
        report.reference_kind,
        report
            .reference_used(settings.stride)
            .map_or(0, |r| r.pixels)
    );
    assert!(
        change.abs() <= 0.10,
        "the bunny changed {:.1} %",
        change * 100.0
    );
    assert_eq!(bare_report.reference_kind, Some(ReferenceKind::Fallback));
    // Matched to every real pixel (the person's clothes), it would not.
    let every = ColorTransferSettings {
        reference: ReferenceSettings {
            region: ReferenceRegion::Room,
            ..settings.reference
        },
        ..settings
    };
    let (clothes, clothes_report, _) = run(&person, &every);
    assert_eq!(clothes_report.reference_kind, Some(ReferenceKind::Room));
    let dark = bunny(&clothes) / on_cloth - 1.0;
    eprintln!("matched to every real pixel: {:+.1} %", dark * 100.0);
    assert!(
        dark.abs() > 0.10,
        "every real pixel moved the bunny only {:.1} %",
        dark * 100.0
    );
}

/// The view's object target, read back (one byte a pixel, row-major).
fn read_objects(renderer: &Renderer, targets: &super::FrameTargets) -> Vec<u8> {
    let scene = targets.scene.as_ref().expect("a mesh pass");
    read_texture(renderer, &scene.objects.texture, targets.size(), 1)
}

/// The view's people's depth (their imposters'), read back: whether a card covers each pixel.
fn read_people(renderer: &Renderer, targets: &super::FrameTargets) -> Vec<bool> {
    let people = targets.people.as_ref().expect("imposter targets");
    read_texture(renderer, &people.real_depth.texture, targets.size(), 4)
        .chunks_exact(4)
        .map(|d| f32::from_le_bytes([d[0], d[1], d[2], d[3]]) > 0.0)
        .collect()
}

/// A depth target's values, read back row-major (0 for a target the view does not have).
fn read_depth(renderer: &Renderer, texture: Option<&wgpu::Texture>, size: (u32, u32)) -> Vec<f32> {
    match texture {
        Some(t) => read_texture(renderer, t, size, 4)
            .chunks_exact(4)
            .map(|d| f32::from_le_bytes([d[0], d[1], d[2], d[3]]))
            .collect(),
        None => vec![0.0; (size.0 * size.1) as usize],
    }
}

/// Per pixel, whether the view's meshes are nearer than the real thing there, as its depths
/// say (reversed Z): the people's real depth and the phantoms' depth, the nearer of them, and
/// the mesh pass's. The composite's depth inputs, for the f64 composite.
fn read_nearer(renderer: &Renderer, targets: &super::FrameTargets) -> Vec<bool> {
    let size = targets.size();
    let scene = read_depth(
        renderer,
        targets.scene.as_ref().map(|s| &s.depth.texture),
        size,
    );
    let people = read_depth(
        renderer,
        targets.people.as_ref().map(|p| &p.real_depth.texture),
        size,
    );
    let phantoms = read_depth(
        renderer,
        targets.phantom_depth.as_ref().map(|d| &d.texture),
        size,
    );
    (0..scene.len())
        .map(|i| {
            let real = people[i].max(phantoms[i]);
            real > 0.0 && scene[i] > real
        })
        .collect()
}

/// A texture's texels of `texel` bytes, read back row-major.
fn read_texture(
    renderer: &Renderer,
    texture: &wgpu::Texture,
    (w, h): (u32, u32),
    texel: u32,
) -> Vec<u8> {
    let row = (w * texel).next_multiple_of(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT);
    let device = renderer.device();
    let buffer = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("objects readback"),
        size: u64::from(row * h),
        usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    let mut encoder = device.create_command_encoder(&Default::default());
    encoder.copy_texture_to_buffer(
        texture.as_image_copy(),
        wgpu::TexelCopyBufferInfo {
            buffer: &buffer,
            layout: wgpu::TexelCopyBufferLayout {
                offset: 0,
                bytes_per_row: Some(row),
                rows_per_image: Some(h),
            },
        },
        wgpu::Extent3d {
            width: w,
            height: h,
            depth_or_array_layers: 1,
        },
    );
    renderer.queue().submit([encoder.finish()]);
    buffer
        .slice(..)
        .map_async(wgpu::MapMode::Read, |r| r.expect("maps"));
    device
        .poll(wgpu::PollType::Wait {
            submission_index: None,
            timeout: Some(super::GPU_WAIT_TIMEOUT),
        })
        .expect("poll");
    let bytes = buffer.slice(..).get_mapped_range().expect("mapped");
    bytes
        .chunks_exact(row as usize)
        .flat_map(|r| r[..(w * texel) as usize].to_vec())
        .collect()
}

/// Each object's mean l (log luminance, l-alpha-beta) over its covered render pixels, before
/// the transfer and after it (the object's own where it has one, else the whole render's).
fn object_l(reference: &Composited, objects: &[u8], render: &[[f64; 4]]) -> [[f64; 2]; 2] {
    let m = color_transfer::Matrices::default();
    std::array::from_fn(|o| {
        let transfer = reference.object_transfers[o]
            .or(reference.transfer)
            .expect("a transfer");
        let (mut before, mut after, mut n) = (0.0, 0.0, 0u32);
        for (i, px) in render.iter().enumerate() {
            if usize::from(objects[i]) == o + 1 && px[3] >= 0.5 {
                let lab = m.rgb_to_lab([px[0], px[1], px[2]]);
                before += lab[0];
                after += transfer.apply(lab)[0];
                n += 1;
            }
        }
        assert!(n > 200, "object {}: {n} pixels", o + 1);
        [before / f64::from(n), after / f64::from(n)]
    })
}

/// Per-object matching on the GPU against f64, and its point: a bright and a dark object
/// keep their contrast, which matching the whole render as one population compresses.
#[test]
fn objects_matched_one_by_one_match_the_reference_and_keep_their_contrast() {
    crate::skip_without_gpu!();
    let gpu = crate::test_gpu::gpu();
    let json = r#"{
        "name": "a white bunny and a dark box",
        "light": {"kind": "directional", "direction": [-0.4, -1.0, -0.3],
                  "color": [1.0, 0.8, 0.55], "intensity": 2.5},
        "ambient": [0.04, 0.07, 0.14],
        "meshes": [
            {"id": "bunny", "name": "Stanford bunny", "obj": "bunny_small.obj",
             "albedo": [0.85, 0.82, 0.78], "translation": [0.3, 0.58506, -0.1409],
             "rotation": [0.0, 0.34202, 0.0, 0.93969], "scale": 5.0},
            {"id": "box", "name": "Box", "obj": "cube.obj", "albedo": [0.12, 0.1, 0.09],
             "translation": [-0.4, 0.9, 0.0], "scale": 0.3}
        ],
        "phantoms": [{"id": "table", "quad": {"center": [0.0, 0.75, 0.0], "size": [1.6, 1.0]}}]
    }"#;
    let scene = Scene::from_json_str(json, &repo().join("scenes")).expect("scene");
    let mut renderer = Renderer::new(gpu, &scene).expect("renderer");
    let room = KeyedRoom::table_scene(320, 180);
    // A table in light that moves the render's colour without clipping it.
    let (table, _) = room.frame([0.6, 0.57, 0.53], None, 9);
    let camera = opaque(&table);
    let keyer = Keyer::new(KeyColor(room.key), KeyParams::default()).expect("keyer");
    let quads = surface_quads(&scene);
    let mut contrast = [0.0; 2];
    for (i, per_object) in [false, true].into_iter().enumerate() {
        let settings = ColorTransferSettings {
            per_object,
            ..Default::default()
        };
        let mut targets = renderer.targets(room.width, room.height).expect("targets");
        let mut out = Vec::new();
        let report = renderer
            .render_frame(
                &mut targets,
                Some(&camera),
                &room.pose,
                Some(&keyer),
                &TransferRequest::from_settings(&settings),
                &mut out,
            )
            .expect("frame")
            .transfer
            .expect("statistics ran");
        let render = widen(&renderer.read_render(&targets).expect("render"));
        let objects = if per_object {
            read_objects(&renderer, &targets)
        } else {
            // The object target is written only for frames matched object by object.
            let mut t = renderer.targets(room.width, room.height).expect("targets");
            renderer
                .render_frame(
                    &mut t,
                    Some(&camera),
                    &room.pose,
                    Some(&keyer),
                    &TransferRequest::from_settings(&ColorTransferSettings {
                        per_object: true,
                        ..settings
                    }),
                    &mut Vec::new(),
                )
                .expect("frame");
            read_objects(&renderer, &t)
        };
        let keyed = key_alone(&keyer, &camera, (room.width, room.height));
        let nearer = read_nearer(&renderer, &targets);
        let frame = Frame {
            width: room.width,
            height: room.height,
            video_srgb: &keyed,
            render_linear: &render,
            keyed: Some(scene.backdrop_srgb),
            region: RegionInputs {
                pose: Some(&room.pose),
                surfaces: &quads,
                people: None,
            },
            objects: Some(&objects),
            nearer: Some(&nearer),
        };
        let reference = color_transfer::composite(&frame, &settings, None);
        assert_agree("objects", &report, &reference);
        for o in 0..2 {
            let (g, r) = (&report.objects[o], &reference.objects[o]);
            if per_object {
                assert_eq!(g.count, r.count, "object {o} samples");
                let err = color_transfer::relative_error(g, r);
                assert!(err <= STATS_TOLERANCE, "object {o}: {err:e} {g:?} {r:?}");
                assert!(report.object_applied[o], "object {o}'s own transfer");
            }
        }
        assert_within_one_level(&out, &reference.rgba, &keyed);
        // The GPU's frame is the f64 composite's within a level: its transfers are these.
        let [bunny, the_box] = object_l(&reference, &objects, &render);
        contrast[i] = (bunny[1] - the_box[1]) / (bunny[0] - the_box[0]);
    }
    eprintln!(
        "bright-dark contrast (l difference) kept: {:.1} % as one population, {:.1} % object by object",
        contrast[0] * 100.0,
        contrast[1] * 100.0
    );
    assert!(
        (contrast[1] - 1.0).abs() <= 0.03,
        "object by object: {:.3}",
        contrast[1]
    );
    assert!(
        (contrast[0] - 1.0).abs() > 0.10,
        "one population: {:.3}",
        contrast[0]
    );
}

/// A person (another user's imposter) standing in front of the table in dark clothes: on the
/// GPU as in f64, their pixels are left out of the reference, which stays the table's.
#[test]
fn people_on_their_imposters_are_left_out_of_the_reference() {
    crate::skip_without_gpu!();
    let pinhole = KeyedRoom::table_scene(320, 180);
    people_left_out("pinhole", pinhole);
    // Through a lens the cards are ray-cast into the real depth that the region reads.
    let lens = crate::fisheye::tests::with_lens(pinhole.pose, 320, 180, 100.0, None);
    people_left_out(
        "fisheye",
        KeyedRoom {
            pose: lens,
            ..pinhole
        },
    );
}

/// [`people_on_their_imposters_are_left_out_of_the_reference`] seen from `room`'s camera.
fn people_left_out(name: &str, room: KeyedRoom) {
    use crate::{Frame as GpuFrame, Imposter, People};
    use mrdome_model::imposter::Card;

    eprintln!("{name}:");
    let gpu = crate::test_gpu::gpu();
    let scene = table_scene();
    let mut renderer = Renderer::new(gpu, &scene).expect("renderer");
    let (w, h) = (room.width, room.height);
    let (table, _) = room.frame([0.9, 0.85, 0.8], None, 5);
    let table = opaque(&table);
    let keyer = Keyer::new(KeyColor(room.key), KeyParams::default()).expect("keyer");
    // Someone standing just in front of the table's left end, facing this camera; layer 0 is
    // the atlas's stock body.
    let eye = room.pose.position.map(f64::from);
    let card = Card::facing([-0.45, 1.6, 0.7], 0.0, eye);
    let imposters = [Imposter { card, layer: 0 }];
    let settings = ColorTransferSettings::default();
    let request = TransferRequest::from_settings(&settings);
    let mut targets = renderer.targets(w, h).expect("targets");
    let mut run = |renderer: &mut Renderer, camera: &[u8]| {
        let frame = GpuFrame {
            camera_rgba: Some(camera),
            pose: &room.pose,
            keyer: Some(&keyer),
            people: People {
                imposters: &imposters,
                captures: &[],
                casters: &[],
                seen_at: None,
            },
            transfer: &request,
        };
        let mut out = Vec::new();
        let report = renderer
            .render_user_frame(&mut targets, &frame, &mut out)
            .expect("frame");
        let people = read_people(renderer, &targets);
        let render = widen(&renderer.read_render(&targets).expect("render"));
        let nearer = read_nearer(renderer, &targets);
        (
            out,
            report.transfer.expect("statistics ran"),
            (people, nearer),
            render,
        )
    };
    let (_, alone, (people, _), _) = run(&mut renderer, &table);
    let covered = people.iter().filter(|&&p| p).count();
    assert!(covered > 500, "the card covers {covered} pixels");
    // The same person in dark clothes, exactly on their card's silhouette.
    let dressed: Vec<u8> = table
        .chunks_exact(4)
        .zip(&people)
        .flat_map(|(p, &on)| {
            if on {
                [8, 8, 10, 255]
            } else {
                [p[0], p[1], p[2], 255]
            }
        })
        .collect();
    let (out, report, (people_after, nearer), render) = run(&mut renderer, &dressed);
    assert_eq!(people, people_after, "the card stays where it was");
    let keyed = key_alone(&keyer, &dressed, (w, h));
    let quads = surface_quads(&scene);
    let frame = Frame {
        width: w,
        height: h,
        video_srgb: &keyed,
        render_linear: &render,
        keyed: Some(scene.backdrop_srgb),
        region: RegionInputs {
            pose: Some(&room.pose),
            surfaces: &quads,
            people: Some(&people),
        },
        objects: None,
        nearer: Some(&nearer),
    };
    let reference = color_transfer::composite(&frame, &settings, None);
    assert_agree("a person in front", &report, &reference);
    assert_within_one_level(&out, &reference.rgba, &keyed);
    // The dark clothes are nowhere in the reference: the table's statistics are those of the
    // table it leaves visible, within noise of the whole table's.
    assert_eq!(report.reference_kind, Some(ReferenceKind::Surfaces));
    let err = color_transfer::relative_error(&report.surfaces, &alone.surfaces);
    let l_change = (report.surfaces.mean[0] - alone.surfaces.mean[0]).abs();
    eprintln!(
        "{covered} pixels on the card; table samples {} with the person, {}; l moved {l_change:.4}",
        report.surfaces.count, alone.surfaces.count
    );
    assert!(l_change < 0.01, "the table's l moved {l_change} ({err:e})");
    // And the test can fail: the card stands over the table, and without it the clothes count.
    let over_table = keyed
        .chunks_exact(4)
        .zip(&people)
        .filter(|(p, on)| **on && p[3] >= 128)
        .count();
    assert!(
        over_table > 300,
        "{over_table} of the person's pixels over the table"
    );
    let unaware = Frame {
        region: RegionInputs {
            people: None,
            ..frame.region
        },
        ..frame
    };
    let blind = color_transfer::composite(&unaware, &settings, None);
    let reference_l = |c: &Composited| c.reference.expect("a reference").stats.mean[0];
    let blind_change = (reference_l(&blind) - alone.surfaces.mean[0]).abs();
    eprintln!(
        "{over_table} of the person's pixels over the table; without the card l moves {blind_change:.3}"
    );
    assert!(
        blind_change > 0.05,
        "without the card the table's l moved only {blind_change}"
    );
}
