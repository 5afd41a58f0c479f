//! Colour transfer on the GPU against the f64 reference (`mrdome_model::color_transfer`): real
//! photographs, synthetic frames, the mesh pass's own render, temporal smoothing, and the
//! identities. The comparison is always the same: the composite within one 8-bit level of the
//! reference everywhere, the statistics within [`STATS_TOLERANCE`] relative
//! ([`color_transfer::relative_error`]). The hard cases are in `color_hard_cases.rs`.

use std::path::{Path, PathBuf};

use mrdome_protocol::{ColorTransferMode, ColorTransferSettings};

use super::{Gpu, History, Renderer, TransferReport, TransferRequest, as_stored};
use mrdome_model::codec;
use mrdome_model::color::decode_srgb8;
use mrdome_model::color_transfer::synthetic::{synthetic_render, synthetic_video};
use mrdome_model::color_transfer::{self, ChannelStats, Composited, Frame, Matrices, RegionInputs};
use mrdome_model::scene::Scene;

pub(super) const STATS_TOLERANCE: f64 = 1e-4;

/// A renderer with no meshes: only caller-supplied renders are composited.
pub(super) fn compositor(gpu: &Gpu) -> Renderer {
    let scene =
        Scene::from_json_str(r#"{"name": "compositor"}"#, Path::new(".")).expect("empty scene");
    Renderer::new(gpu, &scene).expect("renderer")
}

fn shared_data() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data")
}

/// The render as the GPU stores it (f16), widened for the reference.
pub(super) fn widen(render: &[[f32; 4]]) -> Vec<[f64; 4]> {
    render
        .iter()
        .map(|px| px.map(|c| f64::from(as_stored(c))))
        .collect()
}

/// The GPU composite of `render` over `video` with `request`.
pub(super) fn gpu_composite(
    renderer: &mut Renderer,
    video: &[u8],
    render: &[[f32; 4]],
    (w, h): (u32, u32),
    request: &TransferRequest,
) -> (Vec<u8>, Option<TransferReport>) {
    let mut targets = renderer.composite_targets(w, h).expect("targets");
    renderer.time_statistics(&mut targets);
    let mut out = Vec::new();
    let report = renderer
        .composite(&mut targets, video, render, request, &mut out)
        .expect("composite");
    (out, report.transfer)
}

/// Runs the GPU composite and the f64 reference on the same inputs and checks them against
/// each other; returns both for further checks.
pub(super) fn check_against_reference(
    renderer: &mut Renderer,
    video: &[u8],
    render: &[[f32; 4]],
    size: (u32, u32),
    settings: &ColorTransferSettings,
) -> (Vec<u8>, Option<TransferReport>, Composited) {
    let request = TransferRequest::from_settings(settings);
    let (out, report) = gpu_composite(renderer, video, render, size, &request);
    let wide = widen(render);
    let frame = Frame {
        width: size.0,
        height: size.1,
        video_srgb: video,
        render_linear: &wide,
        keyed: None,
        region: RegionInputs::NONE,
        objects: None,
        nearer: None,
    };
    let reference = color_transfer::composite(&frame, settings, None);
    assert_within_one_level(&out, &reference.rgba, video);
    match &report {
        Some(gpu) => assert_stats_agree(gpu, &reference),
        None => assert!(
            reference.transfer.is_none(),
            "the reference transferred but the GPU ran no statistics"
        ),
    }
    (out, report, reference)
}

pub(super) fn assert_within_one_level(gpu: &[u8], reference: &[u8], video: &[u8]) {
    assert_eq!(gpu.len(), reference.len());
    let worst = gpu
        .chunks_exact(4)
        .zip(reference.chunks_exact(4))
        .map(|(g, r)| {
            g.iter()
                .zip(r)
                .map(|(a, b)| a.abs_diff(*b))
                .max()
                .unwrap_or(0)
        })
        .enumerate()
        .max_by_key(|(_, d)| *d);
    if let Some((i, d)) = worst {
        assert!(
            d <= 1,
            "pixel {i}: GPU {:?}, reference {:?} (video {:?})",
            &gpu[i * 4..i * 4 + 4],
            &reference[i * 4..i * 4 + 4],
            &video[i * 4..i * 4 + 4],
        );
    }
}

pub(super) fn assert_stats_agree(gpu: &TransferReport, reference: &Composited) {
    for (name, g, r) in [
        ("video", &gpu.video, &reference.video),
        ("render", &gpu.render, &reference.render),
    ] {
        assert_eq!(g.count, r.count, "{name} sample count");
        let err = color_transfer::relative_error(g, r);
        assert!(
            err <= STATS_TOLERANCE,
            "{name} statistics: relative error {err:e}\nGPU {g:?}\nf64 {r:?}"
        );
    }
    assert_eq!(
        gpu.applied,
        reference.transfer.is_some(),
        "transfer applied"
    );
    if let Some(t) = &reference.transfer {
        let target = |mean: [f64; 3], variance: [f64; 3]| ChannelStats {
            count: 1,
            mean,
            variance,
        };
        let err = color_transfer::relative_error(
            &target(gpu.target_mean, gpu.target_variance),
            &target(t.target_mean, t.target_variance),
        );
        assert!(
            err <= STATS_TOLERANCE,
            "target statistics: relative error {err:e}"
        );
    }
}

#[test]
fn real_photographs_match_the_reference_both_ways() {
    crate::skip_without_gpu!();
    let gpu = crate::test_gpu::gpu();
    let mut renderer = compositor(gpu);
    let photos = shared_data().join("greenscreen");
    let (video, w, h) = codec::load_image_rgba(&photos.join("greenscreen.jpg")).expect("photo");
    let (person, pw, ph) = codec::load_image_rgba(&photos.join("person.jpg")).expect("photo");
    assert_eq!((pw, ph), (w, h));
    // The keyed person as a "render": its pixels in linear light, covered where not black.
    let render: Vec<[f32; 4]> = person
        .chunks_exact(4)
        .map(|px| {
            let rgb = [0, 1, 2].map(|c| decode_srgb8(px[c]) as f32);
            let covered = px[..3].iter().any(|c| *c > 12);
            [rgb[0], rgb[1], rgb[2], if covered { 1.0 } else { 0.0 }]
        })
        .collect();
    // Against the photo mirrored too, so that the statistics differ more.
    let mirrored: Vec<u8> = video
        .chunks_exact(w as usize * 4)
        .flat_map(|row| {
            row.chunks_exact(4)
                .rev()
                .flatten()
                .copied()
                .collect::<Vec<_>>()
        })
        .collect();
    for mode in [
        ColorTransferMode::RenderToVideo,
        ColorTransferMode::VideoToRender,
    ] {
        for (video, k, m) in [(&video, 0.4, 1.0), (&mirrored, 1.0, 0.5)] {
            let settings = ColorTransferSettings {
                variance_blend: k,
                mean_blend: m,
                mode,
                ..Default::default()
            };
            let (out, report, _) =
                check_against_reference(&mut renderer, video, &render, (w, h), &settings);
            assert!(report.is_some_and(|r| r.applied), "{mode:?}");
            assert!(out != *video, "{mode:?}: the transfer changed nothing");
        }
    }
}

#[test]
fn synthetic_frames_match_the_reference_at_every_stride() {
    crate::skip_without_gpu!();
    let gpu = crate::test_gpu::gpu();
    let mut renderer = compositor(gpu);
    for (w, h) in [(641, 359), (320, 240)] {
        let video = synthetic_video(w, h, 7);
        let render = synthetic_render(w, h, 1.6, 8);
        for stride in [1, 2, 3, 8, 64] {
            let settings = ColorTransferSettings {
                stride,
                ..Default::default()
            };
            let (_, report, reference) =
                check_against_reference(&mut renderer, &video, &render, (w, h), &settings);
            let expected = u64::from(w.div_ceil(stride) * h.div_ceil(stride));
            assert_eq!(reference.video.count, expected, "stride {stride}");
            let report = report.expect("the statistics ran");
            assert!(report.applied);
            // Where the device has timestamps, the statistics pass says how long it took.
            let timed = gpu
                .device()
                .features()
                .contains(wgpu::Features::TIMESTAMP_QUERY);
            let ms = report.statistics_gpu_ms;
            assert_eq!(
                ms.is_some_and(|ms| (0.0..10_000.0).contains(&ms)),
                timed,
                "{ms:?}"
            );
        }
    }
}

#[test]
fn the_mesh_pass_render_matches_the_reference() {
    crate::skip_without_gpu!();
    let gpu = crate::test_gpu::gpu();
    let scene =
        Scene::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenes/demo-dome.json"))
            .expect("demo scene");
    let mut renderer = Renderer::new(gpu, &scene).expect("renderer");
    let (w, h) = (320, 240);
    let mut targets = renderer.targets(w, h).expect("targets");
    let video = synthetic_video(w, h, 3);
    let settings = ColorTransferSettings::default();
    let mut out = Vec::new();
    let report = renderer
        .render_frame(
            &mut targets,
            Some(&video),
            &scene.default_pose(w, h),
            None,
            &TransferRequest::from_settings(&settings),
            &mut out,
        )
        .expect("frame");
    let render = widen(&renderer.read_render(&targets).expect("render readback"));
    let frame = Frame {
        width: w,
        height: h,
        video_srgb: &video,
        render_linear: &render,
        keyed: None,
        region: RegionInputs::NONE,
        objects: None,
        nearer: None,
    };
    let reference = color_transfer::composite(&frame, &settings, None);
    assert!(reference.render.count > 500, "the bunny is in view");
    assert_within_one_level(&out, &reference.rgba, &video);
    assert_stats_agree(&report.transfer.expect("statistics ran"), &reference);
}

#[test]
fn smoothing_blends_the_reference_statistics_on_the_gpu() {
    crate::skip_without_gpu!();
    let gpu = crate::test_gpu::gpu();
    let mut renderer = compositor(gpu);
    let (w, h) = (160, 120);
    let video = synthetic_video(w, h, 21);
    let render = synthetic_render(w, h, 1.2, 22);
    let settings = ColorTransferSettings::default();
    let history = History {
        mean: [-1.5, 0.02, -0.01],
        variance: [0.05, 0.002, 0.001],
        weight: 0.25,
    };
    let request = TransferRequest {
        history: Some(history),
        ..TransferRequest::from_settings(&settings)
    };
    let (out, report) = gpu_composite(&mut renderer, &video, &render, (w, h), &request);
    let report = report.expect("statistics ran");
    let wide = widen(&render);
    let frame = Frame {
        width: w,
        height: h,
        video_srgb: &video,
        render_linear: &wide,
        keyed: None,
        region: RegionInputs::NONE,
        objects: None,
        nearer: None,
    };
    let current = color_transfer::statistics(&frame, 1).video;
    let old = ChannelStats {
        count: 0,
        mean: history.mean.map(f64::from),
        variance: history.variance.map(f64::from),
    };
    let smoothed = color_transfer::smoothing::blend(&old, &current, 0.25);
    let err = color_transfer::relative_error(&report.reference, &smoothed);
    assert!(err <= STATS_TOLERANCE, "smoothed statistics: {err:e}");
    let reference = color_transfer::composite(&frame, &settings, Some(&smoothed));
    assert_within_one_level(&out, &reference.rgba, &video);
    // And the history did change the frame: without it the reference is another image.
    let unsmoothed = color_transfer::composite(&frame, &settings, None);
    assert!(unsmoothed.rgba != reference.rgba);
}

#[test]
fn zero_blends_leave_the_render_as_it_was() {
    crate::skip_without_gpu!();
    let gpu = crate::test_gpu::gpu();
    let mut renderer = compositor(gpu);
    let (w, h) = (200, 150);
    let video = synthetic_video(w, h, 31);
    let render = synthetic_render(w, h, 1.4, 32);
    let still = ColorTransferSettings {
        variance_blend: 0.0,
        mean_blend: 0.0,
        ..Default::default()
    };
    let (out, report, reference) =
        check_against_reference(&mut renderer, &video, &render, (w, h), &still);
    assert!(report.is_some_and(|r| r.applied && r.scale == [1.0; 3]));
    let (plain, _) = gpu_composite(
        &mut renderer,
        &video,
        &render,
        (w, h),
        &TransferRequest::OFF,
    );
    assert_within_one_level(&out, &plain, &video);
    let off = ColorTransferSettings {
        enabled: false,
        ..still
    };
    let frame = Frame {
        width: w,
        height: h,
        video_srgb: &video,
        render_linear: &widen(&render),
        keyed: None,
        region: RegionInputs::NONE,
        objects: None,
        nearer: None,
    };
    assert_within_one_level(
        &reference.rgba,
        &color_transfer::composite(&frame, &off, None).rgba,
        &video,
    );
}

#[test]
fn a_render_identical_to_the_video_is_unchanged() {
    crate::skip_without_gpu!();
    let gpu = crate::test_gpu::gpu();
    let mut renderer = compositor(gpu);
    let (w, h) = (240, 160);
    let video = synthetic_video(w, h, 41);
    // The video itself as a fully covering render, in linear light.
    let render: Vec<[f32; 4]> = video
        .chunks_exact(4)
        .map(|px| {
            let c = |i: usize| decode_srgb8(px[i]) as f32;
            [c(0), c(1), c(2), 1.0]
        })
        .collect();
    let (out, report, _) = check_against_reference(
        &mut renderer,
        &video,
        &render,
        (w, h),
        &ColorTransferSettings::default(),
    );
    let report = report.expect("statistics ran");
    assert!(color_transfer::relative_error(&report.render, &report.video) <= 1e-3);
    assert_within_one_level(&out, &video, &video);
}

#[test]
fn full_blends_reproduce_the_video_statistics() {
    crate::skip_without_gpu!();
    let gpu = crate::test_gpu::gpu();
    let mut renderer = compositor(gpu);
    let (w, h) = (256, 192);
    let video = synthetic_video(w, h, 51);
    let render = synthetic_render(w, h, 0.9, 52);
    let full = ColorTransferSettings {
        variance_blend: 1.0,
        mean_blend: 1.0,
        ..Default::default()
    };
    let (_, report, reference) =
        check_against_reference(&mut renderer, &video, &render, (w, h), &full);
    // The GPU's target is the video's statistics.
    let report = report.expect("statistics ran");
    let target = ChannelStats {
        count: report.video.count,
        mean: report.target_mean,
        variance: report.target_variance,
    };
    assert!(color_transfer::relative_error(&target, &report.video) <= STATS_TOLERANCE);
    // And the transferred render (before the clamp) has them: the map is exact.
    let transfer = reference.transfer.expect("transfer");
    let matrices = Matrices::default();
    let moved: Vec<[f64; 3]> = widen(&render)
        .iter()
        .filter(|px| px[3] >= color_transfer::COVERAGE_THRESHOLD)
        .map(|px| transfer.apply(matrices.rgb_to_lab([px[0], px[1], px[2]])))
        .collect();
    let err = color_transfer::relative_error(&ChannelStats::of(&moved), &reference.video);
    assert!(err <= 1e-9, "transferred render statistics: {err:e}");
}

#[test]
fn keyed_frames_match_the_reference_with_statistics_over_real_pixels_only() {
    crate::skip_without_gpu!();
    use crate::key_pass::KeyPass;
    use mrdome_model::chroma_key::{KeyParams, Keyer};
    use mrdome_protocol::KeyColor;

    let gpu = crate::test_gpu::gpu();
    let scene =
        Scene::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenes/demo-dome.json"))
            .expect("demo scene");
    let mut renderer = Renderer::new(gpu, &scene).expect("renderer");
    // Odd width: the keyed rows are padded, the statistics' texture copies them as they are.
    let (w, h) = (333, 241);
    let key = [20u8, 190, 70];
    // The room's left part is cloth; a soft edge (a blend toward the cloth) gives mattes
    // between 0 and 1 along it.
    let room = synthetic_video(w, h, 11);
    let video: Vec<u8> = room
        .chunks_exact(4)
        .enumerate()
        .flat_map(|(i, px)| {
            let x = (i as u32 % w) as f64;
            let t = ((x - 110.0) / 12.0).clamp(0.0, 1.0);
            let mix =
                |c: usize| (f64::from(key[c]) * (1.0 - t) + f64::from(px[c]) * t).round() as u8;
            [mix(0), mix(1), mix(2), 255]
        })
        .collect();
    let keyer = Keyer::new(KeyColor(key), KeyParams::default()).expect("keyer");
    let mut targets = renderer.targets(w, h).expect("targets");
    let settings = ColorTransferSettings::default();
    let mut out = Vec::new();
    let report = renderer
        .render_frame(
            &mut targets,
            Some(&video),
            &scene.default_pose(w, h),
            Some(&keyer),
            &TransferRequest::from_settings(&settings),
            &mut out,
        )
        .expect("frame");
    // The same key pass alone gives the keyed frame the composite read.
    let pass = KeyPass::new(gpu).expect("key pass");
    let mut alone = pass.standalone(w, h, &keyer).expect("key targets");
    let mut keyed = Vec::new();
    pass.key_frame(&mut alone, &keyer, &video, &mut keyed)
        .expect("key");
    let render = widen(&renderer.read_render(&targets).expect("render readback"));
    let frame = Frame {
        width: w,
        height: h,
        video_srgb: &keyed,
        render_linear: &render,
        keyed: Some(scene.backdrop_srgb),
        region: RegionInputs::NONE,
        objects: None,
        nearer: None,
    };
    let reference = color_transfer::composite(&frame, &settings, None);
    let real = keyed.chunks_exact(4).filter(|p| p[3] >= 128).count();
    assert!(
        real > 0 && real < (w * h) as usize * 3 / 4,
        "{real} real pixels"
    );
    assert_eq!(reference.video.count as usize, real);
    assert!(reference.render.count > 200, "the bunny is in view");
    assert_within_one_level(&out, &reference.rgba, &keyed);
    assert_stats_agree(&report.transfer.expect("statistics ran"), &reference);
    // The cloth shows the backdrop where nothing is drawn.
    let [r, g, b] = scene.backdrop_srgb;
    assert_eq!(&out[..4], &[r, g, b, 255]);
}
