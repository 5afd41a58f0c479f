//! The colour transfer's hard cases from DESIGN.md on the GPU, each against the f64 reference:
//! black and white frames, a flat render (zero variance), one covered pixel and none, frames
//! of 1x1 and of sizes that are not multiples of anything, an 8192x8192 frame whose tiny
//! variance a sum of squares in f32 would lose, and saturated colours pushed out of gamut.

use mrdome_protocol::{ColorTransferMode, ColorTransferSettings};

use super::TransferRequest;
use super::color_tests::{
    STATS_TOLERANCE, assert_within_one_level, check_against_reference, compositor, gpu_composite,
    widen,
};
use mrdome_model::color::decode_srgb8;
use mrdome_model::color_transfer::synthetic::{synthetic_render, synthetic_video};
use mrdome_model::color_transfer::{self, ChannelStats, Frame, Matrices};
use mrdome_model::rng::SplitMix64;

fn both_modes() -> [ColorTransferSettings; 2] {
    [
        ColorTransferMode::RenderToVideo,
        ColorTransferMode::VideoToRender,
    ]
    .map(|mode| ColorTransferSettings {
        mode,
        ..Default::default()
    })
}

fn flat_video(w: u32, h: u32, rgb: [u8; 3]) -> Vec<u8> {
    [rgb[0], rgb[1], rgb[2], 255].repeat((w * h) as usize)
}

#[test]
fn black_and_white_frames_give_finite_matching_pixels() {
    crate::skip_without_gpu!();
    let gpu = crate::test_gpu::gpu();
    let mut renderer = compositor(gpu);
    let (w, h) = (96, 64);
    for video in [flat_video(w, h, [0; 3]), flat_video(w, h, [255; 3])] {
        for render in [
            vec![[0.0, 0.0, 0.0, 1.0]; (w * h) as usize],
            vec![[1.0, 1.0, 1.0, 1.0]; (w * h) as usize],
            synthetic_render(w, h, 1.3, 1),
        ] {
            for settings in both_modes() {
                let (_, report, _) =
                    check_against_reference(&mut renderer, &video, &render, (w, h), &settings);
                let report = report.expect("statistics ran");
                let values = [report.target_mean, report.target_variance, report.scale];
                assert!(values.iter().flatten().all(|v| v.is_finite()), "{report:?}");
            }
        }
    }
}

#[test]
fn a_flat_render_only_moves_its_mean() {
    crate::skip_without_gpu!();
    let gpu = crate::test_gpu::gpu();
    let mut renderer = compositor(gpu);
    let (w, h) = (120, 80);
    let video = synthetic_video(w, h, 5);
    let render = vec![[0.3, 0.5, 0.2, 1.0]; (w * h) as usize];
    let (out, report, _) = check_against_reference(
        &mut renderer,
        &video,
        &render,
        (w, h),
        &ColorTransferSettings::default(),
    );
    let report = report.expect("statistics ran");
    // Zero variance: no scale (and no 0/0), the mean moves to the video's.
    assert_eq!(report.scale, [1.0; 3]);
    assert!(report.render.variance.iter().all(|v| *v < 1e-12));
    let moved = ChannelStats {
        mean: report.target_mean,
        ..report.video
    };
    assert!(color_transfer::relative_error(&moved, &report.video) <= STATS_TOLERANCE);
    let first = &out[..4];
    assert!(
        out.chunks_exact(4).all(|px| px == first),
        "one colour in, one colour out"
    );
}

#[test]
fn one_covered_pixel_and_none() {
    crate::skip_without_gpu!();
    let gpu = crate::test_gpu::gpu();
    let mut renderer = compositor(gpu);
    let (w, h) = (64, 48);
    let video = synthetic_video(w, h, 9);
    let mut render = vec![[0.0f32; 4]; (w * h) as usize];
    // Half coverage on other pixels draws them but keeps them out of the statistics.
    render[5] = [0.6, 0.2, 0.1, 0.4];
    for settings in both_modes() {
        let (out, report, _) =
            check_against_reference(&mut renderer, &video, &render, (w, h), &settings);
        assert!(report.is_none_or(|r| !r.applied), "{settings:?}");
        // Pixel 5 (bytes 20..24) is drawn at a = 0.4; every other pixel is the video.
        assert_eq!(
            out[..20],
            video[..20],
            "uncovered pixels are the video, byte for byte"
        );
        assert_eq!(
            out[24..],
            video[24..],
            "uncovered pixels are the video, byte for byte"
        );
    }
    render[w as usize * 20 + 30] = [0.9, 0.4, 0.2, 1.0];
    for settings in both_modes() {
        let (_, report, _) =
            check_against_reference(&mut renderer, &video, &render, (w, h), &settings);
        let report = report.expect("statistics ran");
        assert_eq!(report.render.count, 1);
        assert!(report.applied);
    }
    // Nothing covered at all: no statistics run and the video comes back unchanged.
    let empty = vec![[0.0f32; 4]; (w * h) as usize];
    for settings in both_modes() {
        let request = TransferRequest::from_settings(&settings);
        let (out, report) = gpu_composite(&mut renderer, &video, &empty, (w, h), &request);
        assert!(report.is_none());
        assert!(out == video, "{settings:?}");
    }
}

#[test]
fn tiny_and_odd_sizes_match_the_reference() {
    crate::skip_without_gpu!();
    let gpu = crate::test_gpu::gpu();
    // Keyed, the statistics read the key's output (rows padded to 64 pixels); unkeyed, the
    // tightly packed camera buffer, whose rows of an odd width start anywhere in a group of 4.
    let mut keyed = compositor(gpu);
    let unkeyed = mrdome_model::scene::Scene::from_json_str(
        r#"{"name": "compositor", "keying": {"enabled": false}}"#,
        std::path::Path::new("."),
    )
    .expect("empty scene");
    let mut unkeyed = super::Renderer::new(gpu, &unkeyed).expect("renderer");
    for (w, h) in [(1, 1), (641, 359), (8191, 3), (3, 97)] {
        for renderer in [&mut keyed, &mut unkeyed] {
            let video = synthetic_video(w, h, u64::from(w * h));
            let mut render = synthetic_render(w, h, 1.1, 2);
            // Every frame has a covered pixel, however small.
            render[0] = [0.4, 0.3, 0.2, 1.0];
            for settings in both_modes() {
                for stride in [1, 4] {
                    let settings = ColorTransferSettings { stride, ..settings };
                    let (_, report, _) =
                        check_against_reference(renderer, &video, &render, (w, h), &settings);
                    assert!(report.is_some(), "{w}x{h}");
                }
            }
        }
    }
}

/// An 8192x8192 frame of one colour with every channel one level up or down at random: a
/// variance of ~1e-5 on means of ~1, which a sum of squares in f32 loses entirely. Only the
/// statistics run; the reference is exact from the 27 colours' counts.
#[test]
fn statistics_of_a_large_nearly_flat_frame_match_f64() {
    crate::skip_without_gpu!();
    let gpu = crate::test_gpu::gpu();
    let renderer = compositor(gpu);
    let (w, h) = (8192u32, 8192u32);
    let base = [118u8, 141, 97];
    let mut rng = SplitMix64::new(0x5eed_8192);
    let mut counts = [0u64; 27];
    let mut video = Vec::with_capacity((w * h * 4) as usize);
    for _ in 0..w * h {
        let pick = (rng.next_f32() * 27.0) as usize % 27;
        counts[pick] += 1;
        let step = [pick % 3, pick / 3 % 3, pick / 9];
        video.extend(std::array::from_fn::<u8, 3, _>(|c| {
            base[c] + step[c] as u8 - 1
        }));
        video.push(255);
    }
    let matrices = Matrices::default();
    let palette: Vec<([f64; 3], u64)> = (0..27)
        .map(|pick| {
            let step = [pick % 3, pick / 3 % 3, pick / 9];
            let rgb = std::array::from_fn(|c| decode_srgb8(base[c] + step[c] as u8 - 1));
            (matrices.rgb_to_lab(rgb), counts[pick])
        })
        .collect();
    let reference = ChannelStats::of_weighted(&palette);
    assert!(
        reference.variance.iter().all(|v| *v > 1e-7 && *v < 1e-4),
        "{reference:?}"
    );
    let mut targets = renderer
        .statistics_targets(w, h, false)
        .expect("8192x8192 statistics targets");
    let request = TransferRequest::from_settings(&ColorTransferSettings::default());
    let (report, _) = renderer
        .statistics(&mut targets, &video, None, &request)
        .expect("statistics");
    assert_eq!(report.video.count, u64::from(w * h));
    let err = color_transfer::relative_error(&report.video, &reference);
    assert!(
        err <= STATS_TOLERANCE,
        "relative error {err:e}\nGPU {:?}\nf64 {reference:?}",
        report.video
    );
}

#[test]
fn saturated_colours_leave_the_gamut_clamped_not_wrapped() {
    crate::skip_without_gpu!();
    let gpu = crate::test_gpu::gpu();
    let mut renderer = compositor(gpu);
    let (w, h) = (90, 60);
    // A render of a deep red and a pale one (less variance than the room's) and a room of pure
    // primaries: matching the room's variance scales the reds' differences up several times,
    // which drives channels far below 0 and above 1.
    let colours = [
        [255, 0, 0],
        [0, 255, 0],
        [0, 0, 255],
        [255, 255, 255],
        [20, 20, 20],
    ];
    let mut rng = SplitMix64::new(77);
    let video: Vec<u8> = (0..w * h)
        .flat_map(|_| {
            let c = colours[(rng.next_f32() * 5.0) as usize % 5];
            [c[0], c[1], c[2], 255]
        })
        .collect();
    let reds = [[2.0, 0.02, 0.02], [0.8, 0.5, 0.4]];
    let render: Vec<[f32; 4]> = (0..(w * h) as usize)
        .map(|i| {
            let p = reds[i % 2];
            [p[0], p[1], p[2], 1.0]
        })
        .collect();
    let settings = ColorTransferSettings {
        variance_blend: 1.0,
        ..Default::default()
    };
    let request = TransferRequest::from_settings(&settings);
    let (out, report) = gpu_composite(&mut renderer, &video, &render, (w, h), &request);
    let transfer = report.and_then(|r| r.transfer()).expect("transfer applied");
    let wide = widen(&render);
    let frame = Frame {
        width: w,
        height: h,
        video_srgb: &video,
        render_linear: &wide,
        keyed: None,
        region: color_transfer::RegionInputs::NONE,
        objects: None,
        nearer: None,
    };
    // The same map per pixel in f64: saturated colours sit where the inverse matrices cancel,
    // so the f32 statistics' last digits would move channels near 0 by more than a level.
    let reference = color_transfer::composite_with(&frame, settings.mode, Some(&transfer));
    assert_within_one_level(&out, &reference, &video);
    let matrices = Matrices::default();
    let (mut below, mut above) = (0, 0);
    for (px, r) in out.chunks_exact(4).zip(&wide) {
        let unclamped =
            matrices.lab_to_rgb(transfer.apply(matrices.rgb_to_lab([r[0], r[1], r[2]])));
        for c in 0..3 {
            if unclamped[c] < -0.05 {
                below += 1;
                assert!(
                    px[c] <= 1,
                    "{unclamped:?} -> {px:?}: a value below 0 wrapped"
                );
            }
            if unclamped[c] > 1.05 {
                above += 1;
                assert!(
                    px[c] >= 254,
                    "{unclamped:?} -> {px:?}: a value above 1 wrapped"
                );
            }
        }
    }
    assert!(
        below > 0 && above > 0,
        "the case must leave the gamut both ways ({below} below, {above} above)"
    );
}
