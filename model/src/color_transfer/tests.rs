//! The f64 reference itself: the matrices and their inverses, the colour space's known values,
//! the statistics, the transfer's identities and the composite's edge cases.

use mrdome_protocol::{ColorTransferMode, ColorTransferSettings};

use super::*;
use crate::color::composite_pixel;

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

#[test]
fn inverses_are_computed_not_copied() {
    let m = Matrices::default();
    for (forward, inverse) in [
        (m.lms_from_rgb, m.rgb_from_lms),
        (m.lab_from_log_lms, m.log_lms_from_lab),
    ] {
        let product = mat_mul(&forward, &inverse);
        for (r, row) in product.iter().enumerate() {
            for (c, v) in row.iter().enumerate() {
                let identity = if r == c { 1.0 } else { 0.0 };
                assert!(close(*v, identity, 1e-12), "{product:?}");
            }
        }
    }
    // The paper prints an LMS-to-RGB matrix that inverts a slightly different forward matrix
    // (0.1228 in its third row): close to ours, but not it.
    let printed: Mat3 = [
        [4.4679, -3.5873, 0.1193],
        [-1.2186, 2.3809, -0.1624],
        [0.0497, -0.2439, 1.2045],
    ];
    let largest = (0..9)
        .map(|i| (m.rgb_from_lms[i / 3][i % 3] - printed[i / 3][i % 3]).abs())
        .fold(0.0, f64::max);
    assert!(largest > 1e-4 && largest < 0.05, "{largest}");
}

#[test]
fn l_alpha_beta_rows_are_orthonormal() {
    let a = lab_from_log_lms();
    for r in 0..3 {
        for s in 0..3 {
            let dot: f64 = (0..3).map(|c| a[r][c] * a[s][c]).sum();
            assert!(close(dot, if r == s { 1.0 } else { 0.0 }, 1e-15));
        }
    }
}

#[test]
fn known_colours_and_round_trips() {
    let m = Matrices::default();
    // White: LMS are the rows' sums; l-alpha-beta by the definition, written out.
    let (l, mm, s) = (0.9996f64.log10(), 0.9993f64.log10(), 0.9973f64.log10());
    let white = m.rgb_to_lab([1.0; 3]);
    let expected = [
        (l + mm + s) / 3f64.sqrt(),
        (l + mm - 2.0 * s) / 6f64.sqrt(),
        (l - mm) / 2f64.sqrt(),
    ];
    for c in 0..3 {
        assert!(
            close(white[c], expected[c], 1e-15),
            "{white:?} {expected:?}"
        );
    }
    // Black floors every cone at 1e-6: l = 3 * -6 / sqrt 3, no chroma.
    let black = m.rgb_to_lab([0.0; 3]);
    assert!(close(black[0], -18.0 / 3f64.sqrt(), 1e-12) && black[1].abs() < 1e-12);
    for rgb in [
        [0.5, 0.2, 0.9],
        [1e-4, 0.3, 0.02],
        [2.5, 1.0, 0.1],
        [1.0, 1.0, 1.0],
    ] {
        let back = m.lab_to_rgb(m.rgb_to_lab(rgb));
        for c in 0..3 {
            assert!(
                close(back[c], rgb[c], 1e-12 * rgb[c].max(1.0)),
                "{rgb:?} -> {back:?}"
            );
        }
    }
}

#[test]
fn statistics_are_population_moments() {
    let s = ChannelStats::of(&[
        [1.0, 0.0, 5.0],
        [2.0, 0.0, 5.0],
        [3.0, 0.0, 5.0],
        [4.0, 0.0, 5.0],
    ]);
    assert_eq!(
        (s.count, s.mean, s.variance),
        (4, [2.5, 0.0, 5.0], [1.25, 0.0, 0.0])
    );
    let weighted = ChannelStats::of_weighted(&[([1.0; 3], 3), ([5.0; 3], 1)]);
    let expanded = ChannelStats::of(&[[1.0; 3], [1.0; 3], [1.0; 3], [5.0; 3]]);
    assert_eq!(weighted, expanded);
    assert_eq!(ChannelStats::of(&[]), ChannelStats::default());
}

#[test]
fn transfer_identities_and_the_zero_variance_rule() {
    let source = ChannelStats {
        count: 10,
        mean: [-1.0, 0.1, -0.05],
        variance: [0.04, 0.0, 1e-13],
    };
    let reference = ChannelStats {
        count: 20,
        mean: [-0.5, 0.02, 0.03],
        variance: [0.09, 0.01, 0.002],
    };
    let still = Transfer::between(&source, &reference, 0.0, 0.0).expect("transfer");
    let x = [-0.7, 0.3, 0.2];
    assert_eq!(still.apply(x), x);
    let full = Transfer::between(&source, &reference, 1.0, 1.0).expect("transfer");
    for c in 0..3 {
        assert!(close(full.target_mean[c], reference.mean[c], 1e-15));
        assert!(close(full.target_variance[c], reference.variance[c], 1e-15));
    }
    // Zero (and below-1e-12) variance: only the mean moves.
    assert_eq!((full.scale[1], full.scale[2]), (1.0, 1.0));
    assert!(close(full.scale[0], 1.5, 1e-15));
    let default = Transfer::between(&source, &reference, 0.4, 1.0).expect("transfer");
    assert!(close(default.target_variance[0], 0.04 + 0.4 * 0.05, 1e-15));
    let empty = ChannelStats::default();
    assert!(Transfer::between(&empty, &reference, 0.4, 1.0).is_none());
    assert!(Transfer::between(&source, &empty, 0.4, 1.0).is_none());
}

#[test]
fn composites_without_a_transfer_are_the_plain_composite() {
    let video: Vec<u8> = (0..12 * 4).map(|i| (i * 37 % 256) as u8).collect();
    let render: Vec<[f64; 4]> = (0..12)
        .map(|i| [0.1 * f64::from(i), 0.5, 0.9, f64::from(i % 3) / 2.0])
        .collect();
    let frame = Frame {
        width: 4,
        height: 3,
        video_srgb: &video,
        render_linear: &render,
        keyed: None,
        region: RegionInputs::NONE,
        objects: None,
        nearer: None,
    };
    let plain: Vec<u8> = video
        .chunks_exact(4)
        .zip(&render)
        .flat_map(|(v, r)| composite_pixel([v[0], v[1], v[2], v[3]], *r))
        .collect();
    for mode in [
        ColorTransferMode::RenderToVideo,
        ColorTransferMode::VideoToRender,
    ] {
        let off = ColorTransferSettings {
            enabled: false,
            mode,
            ..Default::default()
        };
        let result = composite(&frame, &off, None);
        assert_eq!((result.rgba, result.transfer), (plain.clone(), None));
    }
    // Nothing covered: no render statistics, no transfer, the video back unchanged.
    let bare = vec![[0.3, 0.3, 0.3, 0.0]; 12];
    let frame = Frame {
        render_linear: &bare,
        keyed: None,
        ..frame
    };
    for mode in [
        ColorTransferMode::RenderToVideo,
        ColorTransferMode::VideoToRender,
    ] {
        let on = ColorTransferSettings {
            mode,
            ..Default::default()
        };
        let result = composite(&frame, &on, None);
        assert_eq!(result.render.count, 0);
        assert_eq!((result.rgba, result.transfer), (video.clone(), None));
    }
}

#[test]
fn relative_error_compares_near_zero_values_absolutely() {
    let a = ChannelStats {
        count: 1,
        mean: [-2.0, 0.0, 1e-5],
        variance: [0.1, 0.0, 0.0],
    };
    let b = ChannelStats {
        mean: [-2.0002, 0.0, 1e-5],
        ..a
    };
    let err = relative_error(&b, &a);
    assert!(close(err, 1e-4, 1e-12), "{err}");
    let c = ChannelStats {
        variance: [0.1, 1e-10, 0.0],
        ..a
    };
    assert!(close(
        relative_error(&c, &a),
        1e-10 / VARIANCE_ERROR_FLOOR,
        1e-15
    ));
    assert!(close(
        relative_error(
            &ChannelStats {
                mean: [-2.0, 0.0, 0.0],
                ..a
            },
            &a
        ),
        1e-5 / MEAN_ERROR_FLOOR,
        1e-12
    ));
}
