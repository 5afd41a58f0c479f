//! One test per validation branch of `CameraFrame::parse`, each asserting its wire code.

use super::*;
use crate::error::ErrorCode;

const LIMITS: Limits = Limits {
    max_frame_bytes: 4096,
    max_frame_pixels: 1024,
    max_width: 64,
    max_height: 32,
    max_fps: 60.0,
};
const JPEG: &[u8] = &[0xff, 0xd8, 0x00, 0x00, 0xff, 0xd9];

fn header() -> CameraFrameHeader {
    let pose = Pose::look_at(
        [0.0, 1.5, 2.5],
        [0.0, 0.35, 0.0],
        Intrinsics::from_vertical_fov(32, 16, 60.0),
    );
    CameraFrameHeader {
        sequence: 7,
        capture_time_us: 123_456,
        pose: pose.expect("valid look-at"),
        format: PixelFormat::Jpeg,
        width: 32,
        height: 16,
        payload_len: JPEG.len() as u32,
    }
}

fn code(msg: &[u8]) -> ErrorCode {
    CameraFrame::parse(msg, &LIMITS)
        .expect_err("should be refused")
        .code()
}

fn code_of(header: CameraFrameHeader, payload: &[u8]) -> ErrorCode {
    code(&header.encode_message(payload))
}

#[test]
fn a_valid_frame_parses_and_borrows_its_payload() {
    let msg = header().encode_message(JPEG);
    assert_eq!(msg.len(), CAMERA_HEADER_LEN + JPEG.len());
    let frame = CameraFrame::parse(&msg, &LIMITS).expect("valid");
    assert_eq!(
        frame.header,
        CameraFrameHeader {
            pose: header().pose.validated().expect("valid"),
            ..header()
        }
    );
    assert_eq!(frame.payload, JPEG);
    assert_eq!(CameraFrame::peek_sequence(&msg), Some(7));
    assert_eq!(CameraFrame::peek_sequence(b"MRDF\x01\x00"), None);
    assert_eq!(CameraFrame::peek_sequence(&[0; 16]), None);
}

#[test]
fn fields_sit_at_their_documented_offsets() {
    let msg = header().encode_message(JPEG);
    assert_eq!(&msg[0..4], b"MRDF");
    assert_eq!(msg[4..8], [1, 0, 84, 0]);
    assert_eq!(msg[8..16], 7u64.to_le_bytes());
    assert_eq!(msg[16..24], 123_456u64.to_le_bytes());
    assert_eq!(msg[36..40], header().pose.orientation[0].to_le_bytes());
    assert_eq!(msg[52..56], header().pose.intrinsics.fx.to_le_bytes());
    assert_eq!(msg[68..72], [1, 0, 0, 0]);
    assert_eq!(msg[72..84], [32, 0, 0, 0, 16, 0, 0, 0, 6, 0, 0, 0]);
}

#[test]
fn a_longer_header_is_skipped_to_its_stated_end() {
    let mut msg = header().encode_message(&[]);
    msg[6..8].copy_from_slice(&90u16.to_le_bytes());
    msg.extend_from_slice(&[0xee; 6]);
    msg.extend_from_slice(JPEG);
    let frame = CameraFrame::parse(&msg, &LIMITS).expect("forward compatible");
    assert_eq!(frame.payload, JPEG);
}

#[test]
fn shorter_than_the_prefix_is_bad_header() {
    assert_eq!(code(b""), ErrorCode::BadHeader);
    assert_eq!(code(b"MRDF\x01\x00\x54"), ErrorCode::BadHeader);
}

#[test]
fn wrong_magic_is_bad_header() {
    let mut msg = header().encode_message(JPEG);
    msg[3] = b'R';
    assert_eq!(code(&msg), ErrorCode::BadHeader);
}

#[test]
fn another_header_version_is_unsupported_version() {
    let mut msg = header().encode_message(JPEG);
    msg[4] = 2;
    assert_eq!(code(&msg), ErrorCode::UnsupportedVersion);
}

#[test]
fn a_header_length_under_84_is_bad_header() {
    let mut msg = header().encode_message(JPEG);
    msg[6] = 83;
    assert_eq!(code(&msg), ErrorCode::BadHeader);
}

#[test]
fn a_message_shorter_than_its_header_is_bad_header() {
    let msg = header().encode_message(&[]);
    assert_eq!(code(&msg[..60]), ErrorCode::BadHeader);
    let mut long = header().encode_message(JPEG);
    long[6..8].copy_from_slice(&200u16.to_le_bytes());
    assert_eq!(code(&long), ErrorCode::BadHeader);
}

#[test]
fn non_zero_reserved_bytes_are_bad_header() {
    for offset in 69..72 {
        let mut msg = header().encode_message(JPEG);
        msg[offset] = 1;
        let error = CameraFrame::parse(&msg, &LIMITS).expect_err("reserved");
        assert_eq!(error, FrameError::Reserved { offset, value: 1 });
        assert_eq!(error.code(), ErrorCode::BadHeader);
    }
}

#[test]
fn an_unknown_pixel_format_is_bad_header() {
    for value in [0, 3, 255] {
        let mut msg = header().encode_message(JPEG);
        msg[68] = value;
        assert_eq!(code(&msg), ErrorCode::BadHeader);
    }
}

#[test]
fn zero_width_or_height_is_bad_dimensions() {
    assert_eq!(
        code_of(
            CameraFrameHeader {
                width: 0,
                ..header()
            },
            JPEG
        ),
        ErrorCode::BadDimensions
    );
    assert_eq!(
        code_of(
            CameraFrameHeader {
                height: 0,
                ..header()
            },
            JPEG
        ),
        ErrorCode::BadDimensions
    );
}

#[test]
fn width_or_height_over_the_limit_is_bad_dimensions() {
    assert_eq!(
        code_of(
            CameraFrameHeader {
                width: 65,
                height: 1,
                ..header()
            },
            JPEG
        ),
        ErrorCode::BadDimensions
    );
    assert_eq!(
        code_of(
            CameraFrameHeader {
                width: 1,
                height: 33,
                ..header()
            },
            JPEG
        ),
        ErrorCode::BadDimensions
    );
    assert!(
        CameraFrame::parse(
            &CameraFrameHeader {
                width: 32,
                height: 32,
                ..header()
            }
            .encode_message(JPEG),
            &LIMITS
        )
        .is_ok()
    );
}

#[test]
fn too_many_pixels_is_frame_too_large() {
    let error = CameraFrame::parse(
        &CameraFrameHeader {
            width: 64,
            height: 17,
            ..header()
        }
        .encode_message(JPEG),
        &LIMITS,
    )
    .expect_err("1088 pixels");
    assert_eq!(error.code(), ErrorCode::FrameTooLarge);
    assert!(error.to_string().contains("1088"), "{error}");
}

#[test]
fn a_payload_over_the_limit_is_frame_too_large() {
    let big = vec![0; 4097];
    let header = CameraFrameHeader {
        payload_len: 4097,
        ..header()
    };
    assert_eq!(code_of(header, &big), ErrorCode::FrameTooLarge);
}

#[test]
fn a_message_length_that_disagrees_is_payload_mismatch() {
    assert_eq!(
        code_of(
            CameraFrameHeader {
                payload_len: 7,
                ..header()
            },
            JPEG
        ),
        ErrorCode::PayloadMismatch
    );
    assert_eq!(
        code_of(
            CameraFrameHeader {
                payload_len: 5,
                ..header()
            },
            JPEG
        ),
        ErrorCode::PayloadMismatch
    );
}

#[test]
fn an_rgba8_payload_of_the_wrong_size_is_payload_mismatch() {
    let rgba = CameraFrameHeader {
        format: PixelFormat::Rgba8,
        width: 2,
        height: 2,
        payload_len: 15,
        ..header()
    };
    assert_eq!(code_of(rgba, &[0; 15]), ErrorCode::PayloadMismatch);
    let exact = CameraFrameHeader {
        payload_len: 16,
        ..rgba
    };
    assert!(CameraFrame::parse(&exact.encode_message(&[0; 16]), &LIMITS).is_ok());
}

#[test]
fn a_jpeg_under_four_bytes_is_payload_mismatch() {
    assert_eq!(
        code_of(
            CameraFrameHeader {
                payload_len: 3,
                ..header()
            },
            &JPEG[..3]
        ),
        ErrorCode::PayloadMismatch
    );
}

#[test]
fn an_invalid_pose_is_bad_pose_and_a_near_unit_one_is_renormalised() {
    let mut bad = header();
    bad.pose.position[1] = f32::NAN;
    assert_eq!(code_of(bad, JPEG), ErrorCode::BadPose);
    let mut scaled = header();
    scaled.pose.orientation = scaled.pose.orientation.map(|q| q * 1.0005);
    let frame_bytes = scaled.encode_message(JPEG);
    let parsed = CameraFrame::parse(&frame_bytes, &LIMITS).expect("near unit");
    let norm: f32 = parsed
        .header
        .pose
        .orientation
        .iter()
        .map(|q| q * q)
        .sum::<f32>()
        .sqrt();
    assert!((norm - 1.0).abs() < 1e-6, "{norm}");
}

#[test]
fn checks_run_in_the_documented_order() {
    // Wrong version and zero size: the version is reported.
    let mut msg = CameraFrameHeader {
        width: 0,
        ..header()
    }
    .encode_message(JPEG);
    msg[4] = 9;
    assert_eq!(code(&msg), ErrorCode::UnsupportedVersion);
    // Too big and a bad pose: the size is reported.
    let mut big = CameraFrameHeader {
        width: 64,
        height: 32,
        ..header()
    };
    big.pose.intrinsics.fx = -1.0;
    assert_eq!(code_of(big, JPEG), ErrorCode::FrameTooLarge);
    // Length mismatch and a bad pose: the length is reported.
    assert_eq!(
        code_of(
            CameraFrameHeader {
                payload_len: 9,
                ..big
            },
            JPEG
        ),
        ErrorCode::FrameTooLarge
    );
    let mut mismatched = CameraFrameHeader {
        payload_len: 9,
        ..header()
    };
    mismatched.pose.intrinsics.fx = -1.0;
    assert_eq!(code_of(mismatched, JPEG), ErrorCode::PayloadMismatch);
}

/// A 32x16 frame through a 190-degree Kannala-Brandt lens (OpenCV-like distortion).
fn fisheye_header() -> CameraFrameHeader {
    let mut header = header();
    header.pose.lens = Lens::KannalaBrandt {
        fov_degrees: 190.0,
        k: [-0.02, 0.003, -0.0005, 0.00002],
    };
    header
}

/// The error `parse` gives for a fisheye header with `edit` applied to its bytes.
fn fisheye_error(edit: impl FnOnce(&mut Vec<u8>)) -> FrameError {
    let mut msg = fisheye_header().encode_message(JPEG);
    edit(&mut msg);
    CameraFrame::parse(&msg, &LIMITS).expect_err("should be refused")
}

#[test]
fn a_pinhole_header_is_84_bytes_and_a_fisheye_108_with_its_lens_at_84() {
    assert_eq!(header().header_len(), 84);
    let msg = fisheye_header().encode_message(JPEG);
    assert_eq!(msg.len(), CAMERA_LENS_HEADER_LEN + JPEG.len());
    assert_eq!(msg[4..8], [1, 0, 108, 0]);
    assert_eq!(msg[84..88], [2, 0, 0, 0]);
    assert_eq!(msg[88..92], 190.0f32.to_le_bytes());
    assert_eq!(msg[92..96], (-0.02f32).to_le_bytes());
    assert_eq!(msg[104..108], 0.00002f32.to_le_bytes());
    // The 84 bytes before the lens are a pinhole header's but for the header length.
    let pinhole = header().encode_message(JPEG);
    assert_eq!(msg[..6], pinhole[..6]);
    assert_eq!(msg[8..84], pinhole[8..84]);
    let frame = CameraFrame::parse(&msg, &LIMITS).expect("valid fisheye");
    assert_eq!(frame.header.pose.lens, fisheye_header().pose.lens);
    assert_eq!(frame.payload, JPEG);
}

#[test]
fn every_lens_model_survives_encode_and_parse() {
    for lens in [
        Lens::Pinhole,
        Lens::Equidistant { fov_degrees: 180.0 },
        Lens::KannalaBrandt {
            fov_degrees: 190.0,
            k: [-0.02, 0.003, -0.0005, 0.00002],
        },
    ] {
        let mut header = header();
        header.pose.lens = lens;
        let msg = header.encode_message(JPEG);
        let frame = CameraFrame::parse(&msg, &LIMITS).expect("valid");
        assert_eq!(frame.header.pose, header.pose.validated().expect("valid"));
    }
}

#[test]
fn a_header_of_108_with_lens_model_0_is_a_pinhole_and_shorter_ones_skip_their_extra_bytes() {
    let mut msg = header().encode_message(&[]);
    msg[6..8].copy_from_slice(&108u16.to_le_bytes());
    msg.extend_from_slice(&[0; 24]);
    msg.extend_from_slice(JPEG);
    let frame = CameraFrame::parse(&msg, &LIMITS).expect("explicit pinhole");
    assert_eq!(frame.header.pose.lens, Lens::Pinhole);
    // Under 108 bytes there is no lens block: the bytes past 84 are skipped, as before lenses.
    let mut msg = header().encode_message(&[]);
    msg[6..8].copy_from_slice(&107u16.to_le_bytes());
    msg.extend_from_slice(&[0xee; 23]);
    msg.extend_from_slice(JPEG);
    let frame = CameraFrame::parse(&msg, &LIMITS).expect("no lens block");
    assert_eq!(frame.header.pose.lens, Lens::Pinhole);
    assert_eq!(frame.payload, JPEG);
}

#[test]
fn a_header_longer_than_108_skips_past_its_lens() {
    let mut msg = fisheye_header().encode_message(&[]);
    msg[6..8].copy_from_slice(&120u16.to_le_bytes());
    msg.extend_from_slice(&[0xee; 12]);
    msg.extend_from_slice(JPEG);
    let frame = CameraFrame::parse(&msg, &LIMITS).expect("forward compatible");
    assert_eq!(frame.header.pose.lens, fisheye_header().pose.lens);
    assert_eq!(frame.payload, JPEG);
}

#[test]
fn an_unknown_lens_model_is_bad_header() {
    for value in [3, 255] {
        let error = fisheye_error(|msg| msg[84] = value);
        assert_eq!(error, FrameError::LensModel { value });
        assert_eq!(error.code(), ErrorCode::BadHeader);
        assert!(error.to_string().contains(&format!("lens model {value}")));
    }
}

#[test]
fn non_zero_lens_reserved_bytes_are_bad_header() {
    for offset in 85..88 {
        let error = fisheye_error(|msg| msg[offset] = 7);
        assert_eq!(error, FrameError::Reserved { offset, value: 7 });
        assert_eq!(error.code(), ErrorCode::BadHeader);
    }
}

#[test]
fn a_field_the_lens_model_lacks_must_be_zero() {
    // Equidistant has no k: a k2 of 0.5 is refused, not dropped.
    let error = fisheye_error(|msg| {
        msg[84] = LENS_EQUIDISTANT;
        msg[92..108].fill(0);
        msg[96..100].copy_from_slice(&0.5f32.to_le_bytes());
    });
    assert_eq!(
        error,
        FrameError::UnusedLensField {
            model: 1,
            field: "k2",
            value: 0.5
        }
    );
    assert_eq!(error.code(), ErrorCode::BadHeader);
    // A pinhole has no field of view either.
    let error = fisheye_error(|msg| msg[84] = LENS_PINHOLE);
    assert_eq!(
        error,
        FrameError::UnusedLensField {
            model: 0,
            field: "fov",
            value: 190.0
        }
    );
}

#[test]
fn a_non_finite_or_out_of_range_fov_is_bad_pose() {
    for fov in [f32::NAN, f32::INFINITY, 0.0, -10.0, 360.0, 400.0] {
        let error = fisheye_error(|msg| msg[88..92].copy_from_slice(&fov.to_le_bytes()));
        assert_eq!(error.code(), ErrorCode::BadPose, "fov {fov}");
        assert!(
            error.to_string().contains("field of view"),
            "fov {fov}: {error}"
        );
    }
}

#[test]
fn a_non_finite_k_is_bad_pose_naming_it() {
    for (i, value) in [(0, f32::NAN), (3, f32::NEG_INFINITY)] {
        let offset = 92 + 4 * i;
        let error =
            fisheye_error(|msg| msg[offset..offset + 4].copy_from_slice(&value.to_le_bytes()));
        assert_eq!(error.code(), ErrorCode::BadPose);
        let name = format!("k{}", i + 1);
        assert!(
            error
                .to_string()
                .contains(&format!("parameter {name} must be finite")),
            "{error}"
        );
    }
}

#[test]
fn a_kannala_brandt_lens_with_no_inverse_in_its_fov_is_bad_pose() {
    // θ_d = θ (1 - 0.3 θ²) stops increasing at θ = 1 / sqrt(0.9) ≈ 60.4 degrees.
    let mut bad = fisheye_header();
    bad.pose.lens = Lens::KannalaBrandt {
        fov_degrees: 150.0,
        k: [-0.3, 0.0, 0.0, 0.0],
    };
    let error = CameraFrame::parse(&bad.encode_message(JPEG), &LIMITS).expect_err("no inverse");
    assert_eq!(error.code(), ErrorCode::BadPose);
    assert!(error.to_string().contains("has no inverse"), "{error}");
    // The same lens within 120 degrees has one.
    bad.pose.lens = Lens::KannalaBrandt {
        fov_degrees: 120.0,
        k: [-0.3, 0.0, 0.0, 0.0],
    };
    assert!(CameraFrame::parse(&bad.encode_message(JPEG), &LIMITS).is_ok());
}

#[test]
fn a_truncated_lens_block_is_bad_header() {
    let msg = fisheye_header().encode_message(&[]);
    assert_eq!(code(&msg[..100]), ErrorCode::BadHeader);
}
