//! The reference region in f64: a dark-clothed visitor crossing the table does not light the
//! bunny, the bunny follows the table's real light within the smoothing's stated time, and the
//! hard cases (no real pixels, a phantom out of view, one pixel, black and saturated video)
//! give finite output and the documented fallback.

use mrdome_protocol::{
    ColorTransferSettings, Intrinsics, Pose, ReferenceFallback, ReferenceKind, ReferenceRegion,
    ReferenceSettings,
};

use super::smoothing::{blend, settle_time_s, weight};
use super::synthetic::{KeyedRoom, Person, paint_real, synthetic_render};
use super::*;
use crate::color::decode_srgb8;

const W: u32 = 320;
const H: u32 = 180;
const FPS: f64 = 30.0;

fn render() -> Vec<[f64; 4]> {
    synthetic_render(W, H, 0.8, 3)
        .iter()
        .map(|px| px.map(f64::from))
        .collect()
}

fn settings(half_life: f32) -> ColorTransferSettings {
    ColorTransferSettings {
        smoothing_half_life_s: half_life,
        ..Default::default()
    }
}

/// One frame's composite with smoothing as the server keeps it: the reference this frame
/// gives, blended into `history` with weight `w`.
struct Smoothed {
    history: Option<ChannelStats>,
}

impl Smoothed {
    fn frame(&mut self, frame: &Frame<'_>, settings: &ColorTransferSettings, w: f64) -> Composited {
        let stats = statistics(frame, settings.stride);
        let reference = choose_reference(&stats, settings, frame.region.has_surfaces());
        let pulled = reference.map(|r| match self.history {
            Some(old) => blend(&old, &r.stats, w),
            None => r.stats,
        });
        if pulled.is_some() {
            self.history = pulled;
        }
        composite(frame, settings, pulled.as_ref())
    }
}

/// The mean linear luminance of the composite over the bunny's pixels that no person covers
/// in any of the frames compared (`hidden`).
fn bunny_luminance(out: &[u8], render: &[[f64; 4]], hidden: &[bool]) -> f64 {
    let (mut sum, mut n) = (0.0, 0);
    for (i, px) in out.chunks_exact(4).enumerate() {
        if render[i][3] >= COVERAGE_THRESHOLD && !hidden[i] {
            let [r, g, b] = [0, 1, 2].map(|c| decode_srgb8(px[c]));
            sum += 0.2126 * r + 0.7152 * g + 0.0722 * b;
            n += 1;
        }
    }
    assert!(n > 500, "{n} bunny pixels");
    sum / f64::from(n)
}

fn room_frame<'a>(
    room: &'a KeyedRoom,
    video: &'a [u8],
    render: &'a [[f64; 4]],
    people: Option<&'a [bool]>,
) -> Frame<'a> {
    Frame {
        width: room.width,
        height: room.height,
        video_srgb: video,
        render_linear: render,
        keyed: Some([58, 63, 74]),
        region: RegionInputs {
            pose: Some(&room.pose),
            surfaces: &room.table,
            people,
        },
        objects: None,
        nearer: None,
    }
}

#[test]
fn a_dark_visitor_crossing_the_table_leaves_the_bunny_within_5_percent() {
    let room = KeyedRoom::table_scene(W, H);
    let render = render();
    let light = [0.9, 0.85, 0.8];
    let settings = settings(1.0);
    let (empty, nobody) = room.frame(light, None, 1);
    let alone = {
        let frame = room_frame(&room, &empty, &render, Some(&nobody));
        let out = composite(&frame, &settings, None);
        assert_eq!(out.reference.map(|r| r.kind), Some(ReferenceKind::Surfaces));
        out
    };
    let w = weight(1.0 / FPS, f64::from(settings.smoothing_half_life_s));
    let mut smoothed = Smoothed { history: None };
    // The same walk with every real pixel as the reference and nobody known: today's region.
    let mut unaware = Smoothed { history: None };
    let everything = ColorTransferSettings {
        reference: ReferenceSettings {
            region: ReferenceRegion::Room,
            ..Default::default()
        },
        ..settings
    };
    let (mut worst, mut worst_unaware) = (0.0f64, 0.0f64);
    for i in 0..45 {
        let person = Person {
            x: 0.1 + 0.8 * f64::from(i) / 44.0,
            top: 0.25,
            half_width: 0.08,
        };
        let (video, silhouette) = room.frame(light, Some(person), 1);
        let frame = room_frame(&room, &video, &render, Some(&silhouette));
        let out = smoothed.frame(&frame, &settings, w);
        assert_eq!(out.reference.map(|r| r.kind), Some(ReferenceKind::Surfaces));
        let base = bunny_luminance(&alone.rgba, &render, &silhouette);
        let with = bunny_luminance(&out.rgba, &render, &silhouette);
        worst = worst.max((with / base - 1.0).abs());
        let blind = room_frame(&room, &video, &render, None);
        let out = unaware.frame(&blind, &everything, w);
        worst_unaware = worst_unaware
            .max((bunny_luminance(&out.rgba, &render, &silhouette) / base - 1.0).abs());
    }
    eprintln!(
        "bunny luminance: {:.2} % at worst with the table as reference, {:.1} % with every real pixel",
        worst * 100.0,
        worst_unaware * 100.0
    );
    assert!(
        worst <= 0.05,
        "the bunny's luminance moved {:.1} %",
        worst * 100.0
    );
    // The walk is a real test: matched to every real pixel, the visitor darkens the bunny.
    assert!(
        worst_unaware > 0.05,
        "every real pixel moved it only {:.1} %",
        worst_unaware * 100.0
    );
}

#[test]
fn the_bunny_follows_the_tables_light_within_the_smoothings_stated_time() {
    let room = KeyedRoom::table_scene(W, H);
    let render = render();
    let half_life = 0.5;
    let settings = settings(half_life);
    let (start, end) = ([0.9, 0.85, 0.8], [0.45 * 1.0, 0.425 * 0.85, 0.4 * 0.65]);
    let ramp_s = 3.0;
    let settle = ramp_s + settle_time_s(f64::from(half_life), 0.9);
    let target = |light: [f64; 3]| {
        let (video, people) = room.frame(light, None, 2);
        let frame = room_frame(&room, &video, &render, Some(&people));
        composite(&frame, &settings, None)
            .transfer
            .expect("transfer")
            .target_mean
    };
    let (before, after) = (target(start), target(end));
    let w = weight(1.0 / FPS, f64::from(half_life));
    let mut smoothed = Smoothed { history: None };
    let frames = (settle * FPS).ceil() as u32;
    let mut last = [0.0; 3];
    for i in 0..=frames {
        let t = f64::from(i) / FPS;
        let a = (t / ramp_s).min(1.0);
        let light = std::array::from_fn(|c| start[c] + a * (end[c] - start[c]));
        let (video, people) = room.frame(light, None, 2);
        let frame = room_frame(&room, &video, &render, Some(&people));
        last = smoothed
            .frame(&frame, &settings, w)
            .transfer
            .expect("transfer")
            .target_mean;
    }
    // Dimmer (l) and warmer (alpha, beta) by more than noise; each channel 90 % of the way.
    for c in 0..3 {
        let change = after[c] - before[c];
        assert!(change.abs() > 0.01, "channel {c} barely changed: {change}");
        let progress = (last[c] - before[c]) / change;
        eprintln!(
            "channel {c}: {:.1} % of the change after {settle:.2} s",
            progress * 100.0
        );
        assert!(
            progress >= 0.9,
            "channel {c}: {:.1} % after {settle:.2} s",
            progress * 100.0
        );
    }
}

/// The hard cases: each gives finite statistics, a finite transfer or none, and the kind the
/// documentation says.
#[test]
fn hard_cases_give_finite_output_and_the_documented_fallback() {
    let room = KeyedRoom::table_scene(W, H);
    let render = render();
    let cloth = room.cloth();
    let (table, _) = room.frame([0.9, 0.9, 0.9], None, 4);
    let one_pixel = room.one_real_pixel(&table);
    let black = paint_real(&table, [0, 0, 0]);
    let saturated = paint_real(&table, [255, 255, 255]);
    let looking_up = Pose::look_at(
        [0.0, 1.75, 2.0],
        [0.0, 3.0, 0.0],
        Intrinsics::from_vertical_fov(W, H, 55.0),
    )
    .expect("pose");
    let single = ReferenceSettings {
        min_pixels: 1,
        min_real_fraction: 0.0,
        ..Default::default()
    };
    let grey = ReferenceSettings {
        fallback: ReferenceFallback::Color([0.5, 0.5, 0.5]),
        ..Default::default()
    };
    /// A case: its name, the video, another pose, the settings and the reference it gives.
    type Case<'a> = (
        &'a str,
        &'a [u8],
        Option<&'a Pose>,
        ReferenceSettings,
        ReferenceKind,
    );
    let cases: [Case<'_>; 7] = [
        (
            "no real pixels",
            &cloth,
            None,
            ReferenceSettings::default(),
            ReferenceKind::Fallback,
        ),
        (
            "no real pixels, grey",
            &cloth,
            None,
            grey,
            ReferenceKind::Fallback,
        ),
        (
            "phantom off screen",
            &table,
            Some(&looking_up),
            ReferenceSettings::default(),
            ReferenceKind::Fallback,
        ),
        (
            "one pixel",
            &one_pixel,
            None,
            single,
            ReferenceKind::Surfaces,
        ),
        (
            "one pixel, too few",
            &one_pixel,
            None,
            ReferenceSettings::default(),
            ReferenceKind::Fallback,
        ),
        (
            "black video",
            &black,
            None,
            ReferenceSettings::default(),
            ReferenceKind::Surfaces,
        ),
        (
            "saturated video",
            &saturated,
            None,
            ReferenceSettings::default(),
            ReferenceKind::Surfaces,
        ),
    ];
    for (name, video, pose, reference, kind) in cases {
        let settings = ColorTransferSettings {
            reference,
            ..Default::default()
        };
        let mut frame = room_frame(&room, video, &render, None);
        if let Some(pose) = pose {
            frame.region.pose = Some(pose);
        }
        let out = composite(&frame, &settings, None);
        let used = out.reference.expect("the render has samples");
        assert_eq!(used.kind, kind, "{name}");
        assert!(
            used.stats
                .mean
                .iter()
                .chain(&used.stats.variance)
                .all(|x| x.is_finite()),
            "{name}: {used:?}"
        );
        if let Some(t) = out.transfer {
            let all = t
                .target_mean
                .iter()
                .chain(&t.target_variance)
                .chain(&t.scale);
            assert!(all.copied().all(f64::is_finite), "{name}: {t:?}");
        }
        // The render's own colour as the fallback moves nothing; a grey one moves it.
        let fallback_render =
            kind == ReferenceKind::Fallback && reference.fallback == ReferenceFallback::Render;
        assert_eq!(out.transfer.is_none(), fallback_render, "{name}");
        if name == "phantom off screen" {
            assert_eq!(out.surface_area, 0, "{name}");
        }
        if name == "one pixel" {
            assert_eq!((used.stats.count, used.pixels), (1, 1), "{name}");
        }
    }
}

/// Per-object mode in f64: a bright and a dark object keep their difference in l exactly (each
/// moves by the light's shift), where one population's variance match compresses it; pixels
/// of no known object take the whole render's transfer.
#[test]
fn objects_matched_one_by_one_keep_their_contrast() {
    let room = KeyedRoom::table_scene(W, H);
    let (video, _) = room.frame([0.6, 0.57, 0.53], None, 6);
    let base = render();
    // The left half of the ellipse is a white object (1), the right a dark one (2), a strip
    // down the middle no known object (0).
    let objects: Vec<u8> = (0..W * H)
        .map(|i| match i % W {
            x if x < W / 2 - 4 => 1,
            x if x > W / 2 + 4 => 2,
            _ => 0,
        })
        .collect();
    let render: Vec<[f64; 4]> = base
        .iter()
        .zip(&objects)
        .map(|(px, &o)| {
            let k = if o == 2 { 0.08 } else { 1.0 };
            [px[0] * k, px[1] * k, px[2] * k, px[3]]
        })
        .collect();
    let m = Matrices::default();
    let mean_l = |out: &Composited, object: u8, after: bool| {
        let (mut sum, mut n) = (0.0, 0.0);
        for (i, px) in render.iter().enumerate() {
            if objects[i] == object && px[3] >= COVERAGE_THRESHOLD {
                let lab = m.rgb_to_lab([px[0], px[1], px[2]]);
                let t = out.object_transfers[usize::from(object) - 1].or(out.transfer);
                sum += if after {
                    t.expect("transfer").apply(lab)[0]
                } else {
                    lab[0]
                };
                n += 1.0;
            }
        }
        sum / n
    };
    let mut kept = [0.0; 2];
    for (i, per_object) in [false, true].into_iter().enumerate() {
        let settings = ColorTransferSettings {
            per_object,
            ..Default::default()
        };
        let frame = Frame {
            objects: Some(&objects),
            ..room_frame(&room, &video, &render, None)
        };
        let out = composite(&frame, &settings, None);
        assert_eq!(out.object_transfers[0].is_some(), per_object);
        assert!(
            out.object_transfers[2..].iter().all(Option::is_none),
            "no samples, no map"
        );
        let before = mean_l(&out, 1, false) - mean_l(&out, 2, false);
        kept[i] = (mean_l(&out, 1, true) - mean_l(&out, 2, true)) / before;
        // Pixels of no known object take the whole render's transfer.
        let strip = (0..render.len())
            .find(|&i| objects[i] == 0 && render[i][3] >= 1.0)
            .expect("a strip pixel");
        let whole = composite_with(&frame, settings.mode, out.transfer.as_ref());
        assert_eq!(
            out.rgba[strip * 4..strip * 4 + 4],
            whole[strip * 4..strip * 4 + 4]
        );
    }
    assert!(
        (kept[1] - 1.0).abs() < 1e-9,
        "object by object: {}",
        kept[1]
    );
    assert!(
        kept[0] < 0.9,
        "one population kept {:.1} %",
        kept[0] * 100.0
    );
}
